"""``analyze``: the steady-state analysis of a network, from event probabilities or a trigger.

Nothing here simulates the network: the loops' chains are coupled through the busy-channel
fixed point (``network.py``); a threshold trigger is turned into event probabilities by a
single-loop model (``events.py``) solved jointly with the fixed point.
"""

from __future__ import annotations

import itertools
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from ebenv.analysis import chain
from ebenv.analysis.events import EventModel, GridModel, InterpolatedModel, MonteCarloModel, ProbabilityModel
from ebenv.analysis.fixedpoint import check_solver_settings
from ebenv.analysis.network import solve_network
from ebenv.analysis.stability import Stability
from ebenv.config import NetworkConfig
from ebenv.outputs import plain
from ebenv.triggers import Always, Never

__all__ = ["AnalysisResult", "analyze", "event_models"]


@dataclass
class AnalysisResult:
    """Steady-state performance of a network from the Markov-chain analysis.

    Network-level statistics pool the loops the way the simulator does (ratios of expected
    counts); ``*_per_loop`` arrays have one row per loop.

    Attributes:
        reliability: ``P(delta_k = 1)`` averaged over the loops; ``reliability_per_loop``.
        busy_prob: per stage ``r = 1..R``, the fraction of stage-r transmissions that
            collide (attempt-weighted over loops); ``busy_prob_per_loop`` ``(M, R)``.
        tx_prob: per stage, the probability that a loop transmits in stage ``r`` in a period
            (mean over loops); ``tx_prob_per_loop`` ``(M, R)``.
        event_prob: ``P(event | m)``, ``m = 0..F`` (the paper's ``p_gamma,1..F, p_gamma,f``),
            pooled over loops; ``event_prob_per_loop`` ``(M, F+1)``.
        event_prob_se: standard errors of ``event_prob`` when a Monte-Carlo model made them.
        delivery_prob: ``P(delivery | event)`` pooled; ``delivery_prob_per_loop``.
        event_rate: ``P(event)``; ``event_rate_per_loop``.
        delay_pmf: stationary ``P(d_k = z)``, ``z = 0..len-1`` (mean over loops);
            ``delay_pmf_per_loop``.
        interdelivery_pmf: ``P(time between deliveries = z)`` (mean over loops).
        mean_delay: ``E[d_k]``; ``mean_delay_per_loop``.
        lqg_cost: mean stage cost ``tr(PW) + E[xtilde' M xtilde]`` (mean over loops), or
            ``None`` when the trigger is given only as event probabilities;
            ``lqg_cost_per_loop``. ``inf`` for a loop that is not mean-square stable (and
            then for the network); never ``nan``.
        stable_per_loop: per loop, whether its estimation error has a finite stationary
            second moment, ``rho(A)^2 lambda_F < 1`` (``docs/analysis.md``, "Stability and
            the ends of the range"); ``None`` when the trigger is given only as event
            probabilities (they do not fix ``lambda_F`` for a threshold). With random
            offsets a loop is unstable if it is in any offset configuration.
        stable: all loops stable (``None`` with ``stable_per_loop``).
        stability_reason_per_loop: per loop, ``None`` if stable, else why not (the criterion
            with its numbers).
        converged, iterations, residual: the fixed point's report (worst over the problems
            solved; several when averaging over sampling offsets). ``converged`` is
            ``False`` when a fixed point stayed above ``tol`` within the budget (a
            :class:`RuntimeWarning` says so too).
        mode: ``"sync"``, ``"async_average"``, ``"async_offsets"`` or
            ``"async_offset_average"`` (per-offset fixed points averaged over offsets).
        n_offset_combinations: offset configurations averaged (1 unless averaging).
        memory: the chain memory ``F`` (``len(event_prob) - 1``).
    """

    reliability: float
    reliability_per_loop: np.ndarray
    busy_prob: np.ndarray
    busy_prob_per_loop: np.ndarray
    tx_prob: np.ndarray
    tx_prob_per_loop: np.ndarray
    event_prob: np.ndarray
    event_prob_per_loop: np.ndarray
    delivery_prob: float
    delivery_prob_per_loop: np.ndarray
    event_rate: float
    event_rate_per_loop: np.ndarray
    delay_pmf: np.ndarray
    delay_pmf_per_loop: np.ndarray
    interdelivery_pmf: np.ndarray
    mean_delay: float
    mean_delay_per_loop: np.ndarray
    lqg_cost: float | None
    lqg_cost_per_loop: np.ndarray | None
    converged: bool
    iterations: int
    residual: float
    mode: str
    n_offset_combinations: int = 1
    memory: int = 1
    event_prob_se: np.ndarray | None = None
    stable_per_loop: np.ndarray | None = None
    stable: bool | None = None
    stability_reason_per_loop: list[str | None] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary (arrays as lists, ``inf``/``nan`` kept as floats)."""
        return {f.name: plain(getattr(self, f.name)) for f in fields(self)}


# --------------------------------------------------------------------------- models


def _trigger_kind(trigger: Any) -> str:
    if isinstance(trigger, Never | Always):
        return "constant"
    if hasattr(trigger, "delta"):
        return "threshold"
    if hasattr(trigger, "p") and np.ndim(trigger.p) == 1:
        return "probability"
    raise ValueError(
        "trigger must be a Threshold (attribute .delta) or an EventProbability (attribute .p, "
        f"one probability per memory index), got {trigger!r}"
    )


def event_models(
    config: NetworkConfig,
    trigger: Any,
    *,
    method: str = "auto",
    grid_cells: int | None = None,
    mc_paths: int = 20000,
    mc_horizon: int = 400,
    seed: int | None = 0,
    interpolate: bool = True,
) -> list[EventModel]:
    """One event model per loop (identical loops share one model object).

    Args:
        config: the network.
        trigger: a ``Threshold`` or ``EventProbability`` for every loop, or a sequence of
            ``M`` of them.
        method: ``"grid"`` (scalar plants, ``F <= 3``), ``"montecarlo"``, or ``"auto"``
            (grid where it applies).
        grid_cells: grid resolution (see :class:`GridModel`).
        mc_paths, mc_horizon, seed: Monte-Carlo settings (see :class:`MonteCarloModel`).
        interpolate: wrap threshold models in a Chebyshev interpolant in ``c``.
    """
    if method not in ("auto", "grid", "montecarlo"):
        raise ValueError(f"method must be 'auto', 'grid' or 'montecarlo', got {method!r}")
    triggers = list(trigger) if isinstance(trigger, Sequence) and not isinstance(trigger, str) else None
    if triggers is not None and len(triggers) != config.M:
        raise ValueError(f"give one trigger for all loops or one per loop (M = {config.M}), got {len(triggers)}")
    per_loop = triggers if triggers is not None else [trigger] * config.M
    cache: dict[Any, EventModel] = {}
    out: list[EventModel] = []
    F = config.memory
    for loop, trig in zip(config.loops, per_loop, strict=True):
        kind = _trigger_kind(trig)
        if kind == "threshold":
            delta = trig.delta
            key = (kind, loop, tuple(np.atleast_1d(np.asarray(delta, float)).tolist()))
        else:
            p_given = [1.0 if isinstance(trig, Always) else 0.0] if kind == "constant" else trig.p
            kind = "probability"
            key = (kind, loop, tuple(float(v) for v in p_given))
        if key not in cache:
            if kind == "probability":
                p = np.asarray(p_given, dtype=np.float64)
                if F is not None:
                    p = p[np.minimum(np.arange(F + 1), p.size - 1)]
                cache[key] = ProbabilityModel(loop, p)
            else:
                use_grid = method == "grid" or (
                    method == "auto" and loop.n == 1 and F is not None and F <= 3 and float(loop.W[0, 0]) > 0
                )
                if use_grid:
                    model: EventModel = GridModel(loop, delta, F, cells=grid_cells)
                else:
                    model = MonteCarloModel(loop, delta, F, paths=mc_paths, horizon=mc_horizon, seed=seed)
                cache[key] = InterpolatedModel(model) if interpolate else model
        out.append(cache[key])
    return out


# --------------------------------------------------------------------------- offsets


def _compositions(n: int, parts: int) -> list[tuple[int, ...]]:
    """All ways to put ``n`` identical loops into ``parts`` offsets."""
    out = []
    for bars in itertools.combinations(range(n + parts - 1), parts - 1):
        prev, comp = -1, []
        for b in bars:
            comp.append(b - prev - 1)
            prev = b
        comp.append(n + parts - 1 - prev - 1)
        out.append(tuple(comp))
    return out


def _offset_problems(
    group_sizes: list[int], T: int, max_combinations: int, samples: int, seed: int | None
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Counts ``(B, U*T)`` of loops of group ``u`` at offset ``t`` and weights ``(B,)``.

    Exact enumeration (multinomial weights) when there are at most ``max_combinations``
    configurations, else ``samples`` configurations drawn uniformly (equal weights).
    """
    per_group = [math.comb(n + T - 1, T - 1) for n in group_sizes]
    total = math.prod(per_group)
    if total <= max_combinations:
        comps = [_compositions(n, T) for n in group_sizes]
        counts, weights = [], []
        log_T = math.log(T)
        for combo in itertools.product(*comps):
            row = np.concatenate([np.asarray(c, dtype=np.float64) for c in combo])
            logw = 0.0
            for n, comp in zip(group_sizes, combo, strict=True):
                logw += math.lgamma(n + 1) - sum(math.lgamma(k + 1) for k in comp) - n * log_T
            counts.append(row)
            weights.append(math.exp(logw))
        w = np.asarray(weights)
        return np.asarray(counts), w / w.sum(), True
    rng = np.random.default_rng(seed)
    counts = np.zeros((samples, len(group_sizes) * T))
    for u, n in enumerate(group_sizes):
        draws = rng.integers(0, T, size=(samples, n))
        for t in range(T):
            counts[:, u * T + t] = np.sum(draws == t, axis=1)
    return counts, np.full(samples, 1.0 / samples), False


# --------------------------------------------------------------------------- analyze


def analyze(
    config: NetworkConfig,
    event_probs: Sequence[float] | np.ndarray | None = None,
    *,
    trigger: Any = None,
    async_method: str = "offsets",
    max_offset_combinations: int = 20000,
    offset_samples: int = 400,
    method: str = "auto",
    grid_cells: int | None = None,
    mc_paths: int = 20000,
    seed: int | None = 0,
    delay_len: int = 51,
    tol: float = 1e-12,
    max_iter: int = 300,
    contention: str = "auto",
    lqg: bool = True,
) -> AnalysisResult:
    """Analyse ``config`` in steady state under Bianchi's assumption.

    Args:
        config: the network.
        event_probs: the trigger as event probabilities ``[p_gamma,1, .., p_gamma,F,
            p_gamma,f]`` (length ``F+1``; the chain's memory is ``len - 1``, whatever
            ``config.memory`` is), or one such row per loop (``(M, F+1)``). The LQG cost is
            then ``None``: it depends on how the events are chosen, not only on their
            probabilities (pass ``trigger=EventProbability(p)`` for coin-flip events).
        trigger: instead of ``event_probs``: a ``Threshold(delta)`` (event probabilities
            computed jointly with the fixed point), an ``EventProbability(p)``, ``Never()``
            (``EventProbability([0])``) or ``Always()`` (``EventProbability([1])``), or one
            per loop.
        async_method: asynchronous networks with random offsets (``T`` set, ``offsets``
            ``None``): ``"offsets"`` averages the per-offset fixed points over the offset
            draws (what a simulation averaging over resets measures), ``"mean_field"`` solves
            one fixed point with the busy probability averaged over offsets.
        max_offset_combinations: enumerate offset configurations exactly up to this many,
            else sample ``offset_samples`` of them.
        method: event model for thresholds: ``"auto"``, ``"grid"`` or ``"montecarlo"``.
        grid_cells, mc_paths, seed: event-model settings.
        delay_len: length of the returned delay distributions.
        tol, max_iter: fixed-point tolerance (a finite number ``> 0``) and iteration budget
            (an integer ``>= 1``) before the root-finding fallback.
        contention: ``"bianchi"`` (the paper's model: one independent busy probability per
            stage; reproduces Table 1's analysis column), ``"exact"`` (synchronous networks:
            the loops' events are independent, each period's contention is resolved exactly;
            much closer to simulation in late stages, see ``docs/analysis.md``) or ``"auto"``
            (``"exact"`` for synchronous networks of at most 64 distinct loop classes, else
            ``"bianchi"``). ``result.extra["contention"]`` says which was used.

        lqg: compute the analytic LQG cost (``False``: ``lqg_cost`` is ``None``). For scalar
            plants with memory ``F >= 2`` it is a large part of the time of a threshold
            analysis; reliability curves can skip it.

    Raises:
        ValueError: invalid inputs, solver settings included. A fixed point that does not
        converge is not an error: ``converged`` is ``False`` and a ``RuntimeWarning`` is issued.
    """
    if not isinstance(config, NetworkConfig):
        raise ValueError(f"config must be a NetworkConfig, got {type(config).__name__}")
    if (event_probs is None) == (trigger is None):
        raise ValueError("give exactly one of event_probs=[...] or trigger=...")
    if async_method not in ("offsets", "mean_field"):
        raise ValueError(f"async_method must be 'offsets' or 'mean_field', got {async_method!r}")
    tol, max_iter = check_solver_settings(tol, max_iter)
    for name, value in (
        ("delay_len", delay_len),
        ("max_offset_combinations", max_offset_combinations),
        ("offset_samples", offset_samples),
        ("mc_paths", mc_paths),
    ):
        _check_count(name, value)
    M = config.M
    ch = config.channel
    R = ch.R
    # ---- per-loop event models
    with_cost = bool(lqg)
    if event_probs is not None:
        g = np.asarray(event_probs, dtype=np.float64)
        if g.ndim == 1:
            g = np.broadcast_to(g, (M, g.size))
        if g.ndim != 2 or g.shape[0] != M or g.shape[1] < 1:
            raise ValueError(f"event_probs must have length F+1 or shape (M = {M}, F+1), got shape {g.shape}")
        if not np.all(np.isfinite(g)) or np.any((g < 0) | (g > 1)):
            raise ValueError(f"event_probs must be probabilities in [0, 1], got {g.tolist()}")
        cache: dict[Any, EventModel] = {}
        models = []
        for j in range(M):
            key = (config.loops[j], tuple(g[j]))
            if key not in cache:
                cache[key] = ProbabilityModel(config.loops[j], g[j])
            models.append(cache[key])
        with_cost = False
    else:
        models = event_models(config, trigger, method=method, grid_cells=grid_cells, mc_paths=mc_paths, seed=seed)
    Fs = {m.F for m in models}
    if len(Fs) != 1:
        raise ValueError(f"all loops need the same memory F, got {sorted(Fs)}")
    F = Fs.pop()
    unique: list[EventModel] = []
    model_index = np.empty(M, dtype=np.int64)
    for j, m in enumerate(models):
        for u, um in enumerate(unique):
            if um is m:
                model_index[j] = u
                break
        else:
            unique.append(m)
            model_index[j] = len(unique) - 1
    U = len(unique)
    group_sizes = [int(np.sum(model_index == u)) for u in range(U)]
    # ---- classes and coupling
    T = ch.T
    weights = np.ones(1)
    if ch.synchronous or (ch.offsets is None and async_method == "mean_field"):
        mode = "sync" if ch.synchronous else "async_average"
        class_model = np.arange(U)
        counts = np.asarray(group_sizes, dtype=np.float64)[None, :]
        offsets = None
        loop_class = model_index.copy()
    elif ch.offsets is not None:
        mode = "async_offsets"
        pairs = sorted({(int(model_index[j]), int(ch.offsets[j])) for j in range(M)})
        class_model = np.array([p[0] for p in pairs])
        offs = np.array([p[1] for p in pairs])
        loop_class = np.array([pairs.index((int(model_index[j]), int(ch.offsets[j]))) for j in range(M)])
        counts = np.bincount(loop_class, minlength=len(pairs)).astype(np.float64)[None, :]
        offsets = offs[None, :]
    else:
        mode = "async_offset_average"
        counts, weights, _exact = _offset_problems(group_sizes, T, max_offset_combinations, offset_samples, seed)
        class_model = np.repeat(np.arange(U), T)
        offsets = np.tile(np.arange(T), U)[None, :]
        loop_class = None
    B, K = counts.shape
    if contention not in ("auto", "bianchi", "exact"):
        raise ValueError(f"contention must be 'auto', 'bianchi' or 'exact', got {contention!r}")
    if contention == "auto":
        contention = "exact" if mode == "sync" and K <= 64 else "bianchi"
    if contention == "exact" and mode != "sync":
        raise ValueError("contention='exact' needs a synchronous network (ChannelConfig.T = None)")
    fixed = all(isinstance(m, ProbabilityModel) for m in unique)

    if fixed:
        g_cls = np.stack([unique[u].p for u in class_model])  # (K, F+1)
        events: Any = g_cls
    else:

        def events(c: np.ndarray, rows: np.ndarray) -> np.ndarray:
            out = np.empty(c.shape + (F + 1,))
            for u in range(U):
                cols = class_model == u
                out[:, cols] = unique[u].event_probs(c[:, cols])
            return out

    sol = solve_network(
        events,
        counts,
        np.asarray(ch.p_alpha),
        ch.p_loss,
        mode="async_offsets" if mode in ("async_offsets", "async_offset_average") else mode,
        T=T,
        offsets=offsets,
        batch=B,
        tol=tol,
        max_iter=max_iter,
        contention=contention,
        raise_on_failure=False,
    )
    fp = sol.fixed_point
    if not np.all(fp.converged):
        warnings.warn(
            f"busy-channel fixed point did not converge for {int(np.sum(~fp.converged))} of {fp.converged.size} "
            f"problem(s) (worst residual {float(np.max(fp.residual)):.3g} > tol {tol:.3g}); the result has "
            "converged=False: try a larger max_iter or a looser tol",
            RuntimeWarning,
            stacklevel=2,
        )
    # ---- per class quantities
    c = sol.c  # (B, K)
    g_all = sol.event_probs  # (B, K, F+1)
    pmf = chain.delay_pmf(g_all, c, delay_len)
    inter = chain.interdelivery_pmf(g_all, c, delay_len)
    with np.errstate(invalid="ignore"):
        mdelay = chain.mean_delay(g_all, c)
    judged = event_probs is None  # event probabilities alone do not fix lambda_F
    verdicts = _class_stability(unique, class_model, c, counts) if judged else None
    cost_cls = None
    if with_cost:
        cost_cls = np.zeros((B, K))
        for u in range(U):
            cols = (class_model[None, :] == u) & (counts > 0)
            if np.any(cols):
                cost_cls[cols] = _costs(unique[u], c[cols])
        # an interpolated cost is finite between its nodes: the verdict has the last word
        cost_cls = np.where(_unstable_mask(verdicts, B, K), np.inf, cost_cls)
    # ---- to loops: weight of class (b, a) for a loop j
    if loop_class is not None:
        W_loop = np.zeros((M, B, K))
        W_loop[np.arange(M), 0, loop_class] = 1.0
    else:
        W_loop = np.zeros((M, B, K))
        for j in range(M):
            u = model_index[j]
            cols = class_model == u
            W_loop[j][:, cols] = weights[:, None] * counts[:, cols] / group_sizes[u]

    used = counts > 0

    def per_loop(x: np.ndarray) -> np.ndarray:
        """Expected value for each loop of a per-class quantity ``x`` (``(B, K, ...)``)."""
        x = np.asarray(x, dtype=np.float64)
        x = np.where(used.reshape(used.shape + (1,) * (x.ndim - 2)), x, 0.0)
        return _weighted_sum(W_loop, x)

    n_loops = weights[:, None] * counts  # expected number of loops in class (b, a), weighted
    rel_loop = per_loop(sol.reliability)
    rate_loop = per_loop(sol.event_rate)
    tx_loop = per_loop(sol.tx)
    busy_loop = _ratio(per_loop(sol.tx * sol.busy), tx_loop)
    occ = sol.pi
    event_loop = _ratio(per_loop(occ * g_all), per_loop(occ))
    delivery_loop = _ratio(rel_loop, rate_loop)
    pmf_loop = per_loop(pmf)
    inter_loop = per_loop(inter)
    mdelay_loop = per_loop(mdelay)
    nl = n_loops[..., None]
    busy = _ratio(np.sum(nl * sol.tx * sol.busy, axis=(0, 1)), np.sum(nl * sol.tx, axis=(0, 1)))
    event_prob = _ratio(np.sum(nl * occ * g_all, axis=(0, 1)), np.sum(nl * occ, axis=(0, 1)))
    cost_loop = per_loop(cost_cls) if cost_cls is not None else None
    stable_loop, reasons = _loop_stability(verdicts, W_loop) if verdicts is not None else (None, None)
    se = None
    ses = [m.event_probs_se for m in unique if m.event_probs_se is not None]
    if ses:
        se = np.max(np.stack(ses), axis=0)
    return AnalysisResult(
        reliability=float(np.mean(rel_loop)),
        reliability_per_loop=rel_loop,
        busy_prob=busy,
        busy_prob_per_loop=busy_loop,
        tx_prob=np.mean(tx_loop, axis=0),
        tx_prob_per_loop=tx_loop,
        event_prob=event_prob,
        event_prob_per_loop=event_loop,
        delivery_prob=float(_ratio(np.sum(rel_loop), np.sum(rate_loop))),
        delivery_prob_per_loop=delivery_loop,
        event_rate=float(np.mean(rate_loop)),
        event_rate_per_loop=rate_loop,
        delay_pmf=np.mean(pmf_loop, axis=0),
        delay_pmf_per_loop=pmf_loop,
        interdelivery_pmf=np.mean(inter_loop, axis=0),
        mean_delay=float(np.mean(mdelay_loop)),
        mean_delay_per_loop=mdelay_loop,
        lqg_cost=float(np.mean(cost_loop)) if cost_loop is not None else None,
        lqg_cost_per_loop=cost_loop,
        converged=bool(np.all(fp.converged)),
        iterations=int(np.max(fp.iterations)),
        residual=float(np.max(fp.residual)),
        mode=mode,
        n_offset_combinations=int(B),
        memory=int(F),
        event_prob_se=se,
        stable_per_loop=stable_loop,
        stable=bool(np.all(stable_loop)) if stable_loop is not None else None,
        stability_reason_per_loop=reasons,
        extra={"R": R, "M": M, "contention": contention},
    )


def _check_count(name: str, value: Any) -> int:
    """An integer ``>= 1`` (not a boolean), else a ``ValueError`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or int(value) < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def _weighted_sum(weights: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``sum_{b,k} weights[j, b, k] x[b, k, ...]`` per loop ``j``, with ``0 * inf = 0``.

    A class with weight 0 for a loop (another plant's class, an offset configuration the
    loop is not in) must not turn the loop's value into ``nan`` when the class' value is
    infinite; a positive weight on ``+inf`` gives ``+inf``.
    """
    finite = np.isfinite(x)
    out = np.tensordot(weights, np.where(finite, x, 0.0), axes=([1, 2], [0, 1]))
    if not np.all(finite):
        hits = np.tensordot(weights, (~finite).astype(np.float64), axes=([1, 2], [0, 1])) > 0
        out = np.where(hits, np.inf, out)
    return out


def _class_stability(
    models: list[EventModel], class_model: np.ndarray, c: np.ndarray, counts: np.ndarray
) -> dict[tuple[int, int], Stability]:
    """The stability verdict of every used class ``(b, k)`` at its delivery probability.

    Less delivery never helps (``lambda_F`` is non-increasing in ``c``), so a model that is
    stable at the smallest ``c`` of its classes is stable at all of them: one verdict then
    serves every class (a threshold on an unstable plant with ``F >= 2`` costs an
    eigenvalue problem per verdict).
    """
    out: dict[tuple[int, int], Stability] = {}
    for u, model in enumerate(models):
        cells = [(int(b), int(k)) for b, k in zip(*np.nonzero(counts > 0), strict=True) if class_model[k] == u]
        if not cells:
            continue
        lowest = min(float(c[b, k]) for b, k in cells)
        first = model.stability(lowest)
        if first.stable:
            out.update(dict.fromkeys(cells, first))
            continue
        memo: dict[float, Stability] = {round(lowest, 12): first}
        for b, k in cells:
            key = round(float(c[b, k]), 12)
            if key not in memo:
                memo[key] = model.stability(key)
            out[(b, k)] = memo[key]
    return out


def _unstable_mask(verdicts: dict[tuple[int, int], Stability] | None, B: int, K: int) -> np.ndarray:
    """``(B, K)``: True where a used class is unstable."""
    mask = np.zeros((B, K), dtype=bool)
    for (b, k), v in (verdicts or {}).items():
        mask[b, k] = not v.stable
    return mask


def _loop_stability(
    verdicts: dict[tuple[int, int], Stability], W_loop: np.ndarray
) -> tuple[np.ndarray, list[str | None]]:
    """Per loop: stable in every class it has weight in; the reason of its worst class."""
    M = W_loop.shape[0]
    stable = np.ones(M, dtype=bool)
    reasons: list[str | None] = [None] * M
    for j in range(M):
        worst: Stability | None = None
        for (b, k), v in verdicts.items():
            if W_loop[j, b, k] > 0 and not v.stable and (worst is None or v.growth > worst.growth):
                worst = v
        if worst is not None:
            stable[j] = False
            reasons[j] = worst.reason
    return stable, reasons


def _ratio(x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(y > 0, x / np.where(y > 0, y, 1.0), 0.0)


def _costs(model: EventModel, c: np.ndarray, nodes: int = 7) -> np.ndarray:
    """LQG cost of ``model`` at every delivery probability of ``c``.

    Few distinct values are computed directly; many (offset averages) by a Chebyshev
    interpolant of ``log(cost - tr(PW))`` on ``[min c, max c]`` through ``nodes`` exact values.
    """
    keys = np.round(np.asarray(c, dtype=np.float64), 12)
    distinct = np.unique(keys)
    if distinct.size <= nodes + 1 or isinstance(model, ProbabilityModel):
        table = {float(k): model.lqg_cost(float(k)) for k in distinct}
        return np.array([table[float(k)] for k in keys])
    from numpy.polynomial import chebyshev

    lo, hi = float(distinct[0]), float(distinct[-1])
    x = np.cos(np.pi * (np.arange(nodes) + 0.5) / nodes)
    base = model.lqg_cost(hi) - model.error_moment(hi)
    vals = np.array([model.error_moment(lo + (hi - lo) * (0.5 + 0.5 * t)) for t in x])
    if not np.all(np.isfinite(vals)) or np.any(vals <= 0):
        return np.array([model.lqg_cost(float(k)) for k in keys])
    coef = chebyshev.chebfit(x, np.log(vals), nodes - 1)
    t = 2.0 * (keys - lo) / (hi - lo) - 1.0
    return base + np.exp(chebyshev.chebval(t, coef))
