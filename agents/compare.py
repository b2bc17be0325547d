"""Every trigger side by side on one network, with the same evaluator, seeds and intervals.

Baselines: never, always, periodic (best period), random (best probability), the constant
threshold with the lowest LQG cost (found with the analytic evaluator, confirmed by
simulation), thresholds per memory index optimised with the analytic evaluator, the
ACK-informed error threshold (constant, and one value per delay with the full budget), the
tuned error-dependent persistence rule and, on synchronous networks, the tuned error splitting
rule (priority access; both :mod:`ebenv.baselines`), any learned PPO triggers and,
last, the centralized scheduler: a lower reference that is *not* a decentralized policy
(synchronous networks only). Each row is evaluated by :func:`ebenv.simulate` with the same
seed and size; where the analysis applies, its prediction is shown next to the simulation.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ebenv.config import NetworkConfig
from ebenv.errors import InvalidInputError
from ebenv.outputs import ResultSet, result_set
from ebenv.plots import threshold_panels
from ebenv.simulate import SimulationResult, simulate
from ebenv.sweep import threshold_sweep
from ebenv.threads import thread_limit
from ebenv.triggers import (
    Always,
    CentralizedScheduler,
    EventProbability,
    Never,
    Periodic,
    Random,
    Threshold,
)
from ebenv.validation import check_float, check_int, check_sequence

__all__ = [
    "Budget",
    "Comparison",
    "Row",
    "compare",
    "markdown_table",
    "results_payload",
    "seed_row",
    "write_outputs",
]


def _checked_list(name: str, values: object, check: Callable[[str, object], Any]) -> tuple[Any, ...]:
    """The non-empty list ``values``, each entry checked by ``check(f"{name}[i]", v)`` (ValueError)."""
    items = check_sequence(name, values)
    if not items:
        raise InvalidInputError(f"{name} must be a non-empty list, got {values!r}")
    return tuple(check(f"{name}[{i}]", v) for i, v in enumerate(items))


@dataclass(frozen=True)
class Budget:
    """How hard to look: Monte-Carlo size and search grids (every value checked: ValueError)."""

    n_networks: int = 128
    n_periods: int = 2000
    burn_in: int = 100
    search_networks: int = 32
    search_periods: int = 500
    periods: tuple[int, ...] = tuple(range(1, 11))
    probabilities: tuple[float, ...] = tuple(np.round(np.linspace(0.05, 1.0, 20), 2))
    sweep: tuple[float, ...] = tuple(np.arange(0.0, 8.01, 0.5))
    analytic_sweep: int = 33
    per_memory: bool = True

    def __post_init__(self) -> None:
        for name in ("n_networks", "n_periods", "search_networks", "search_periods", "analytic_sweep"):
            check_int(f"Budget.{name}", getattr(self, name), minimum=1)
        check_int("Budget.burn_in", self.burn_in, minimum=0)
        lists = {
            "periods": lambda n, v: check_int(n, v, minimum=1),
            "probabilities": lambda n, v: check_float(n, v, low=0.0, high=1.0, low_open=True),
            "sweep": lambda n, v: check_float(n, v, low=0.0),
        }
        for name, check in lists.items():
            object.__setattr__(self, name, _checked_list(f"Budget.{name}", getattr(self, name), check))
        if not isinstance(self.per_memory, bool):
            raise InvalidInputError(f"Budget.per_memory must be true or false, got {self.per_memory!r}")

    def resized(self, n_networks: int | None = None, n_periods: int | None = None) -> Budget:
        """This budget with another evaluation size (``None`` keeps a value; 0 is refused)."""
        changes = {"n_networks": n_networks, "n_periods": n_periods}
        return replace(self, **{k: v for k, v in changes.items() if v is not None})

    @classmethod
    def quick(cls) -> Budget:
        return cls(
            n_networks=16,
            n_periods=200,
            burn_in=20,
            search_networks=8,
            search_periods=100,
            periods=(1, 2, 4),
            probabilities=(0.2, 0.5, 1.0),
            sweep=(0.5, 1.5, 4.0),
            analytic_sweep=5,
            per_memory=False,
        )


@dataclass
class Row:
    """One policy: its simulated statistics and, where one exists, the analytic prediction."""

    name: str
    params: str
    sim: SimulationResult
    analytic: Any = None
    note: str = ""
    #: per-seed statistics of a row over several trained seeds (:func:`seed_row`); empty otherwise
    seeds: list[dict[str, Any]] = field(default_factory=list)

    def record(self) -> dict[str, Any]:
        s, a = self.sim, self.analytic
        costs = [r["lqg_cost"] for r in self.seeds]
        spread = {
            "n_seeds": len(costs) or None,
            "lqg_cost_std": float(np.std(costs, ddof=1)) if len(costs) > 1 else None,
            "lqg_cost_min": min(costs) if costs else None,
            "lqg_cost_max": max(costs) if costs else None,
        }
        return {
            "policy": self.name,
            "params": self.params,
            "lqg_cost": s.lqg_cost,
            "lqg_cost_ci": s.ci["lqg_cost"],
            "reliability": s.reliability,
            "reliability_ci": s.ci["reliability"],
            "event_rate": s.event_rate,
            "event_rate_ci": s.ci["event_rate"],
            "mean_delay": s.mean_delay,
            "analytic_lqg_cost": None if a is None or a.lqg_cost is None else float(a.lqg_cost),
            "analytic_reliability": None if a is None else float(a.reliability),
            "note": self.note,
            **spread,
            **({"per_seed": self.seeds} if self.seeds else {}),
        }


#: The statistics of a :class:`SimulationResult` averaged over the seeds of a :func:`seed_row`.
_AVERAGED = (
    "reliability",
    "lqg_cost",
    "event_rate",
    "mean_delay",
    "reliability_per_loop",
    "busy_prob",
    "event_prob",
    "delay_pmf",
    "lqg_cost_per_loop",
    "event_rate_per_loop",
)


def _seed_mean(results: Sequence[SimulationResult]) -> SimulationResult:
    """The mean over seeds of every statistic; ``ci``: the 95% half-width of that mean over the seeds
    (Student t with ``n - 1`` degrees of freedom), so it measures the spread between training seeds."""
    from scipy.stats import t as student

    first, n = results[0], len(results)
    scale = float(student.ppf(0.975, n - 1)) / np.sqrt(n) if n > 1 else float("nan")
    means = {}
    for name in _AVERAGED:
        means[name] = np.mean([np.asarray(getattr(r, name), dtype=float) for r in results], axis=0)
        if means[name].ndim == 0:
            means[name] = float(means[name])
    ci = {}
    for key in first.ci:
        values = np.array([np.asarray(getattr(r, key, np.nan), dtype=float) for r in results])
        half = values.std(axis=0, ddof=1) * scale if n > 1 else np.full(values.shape[1:], np.nan)
        ci[key] = float(half) if np.ndim(half) == 0 else half
    return replace(
        first,
        **means,
        diverged=any(r.diverged for r in results),
        ci=ci,
        trigger=f"mean of {n} seeds of {first.trigger}",
    )


def seed_row(name: str, triggers: Sequence[Callable], results: Sequence[SimulationResult]) -> Row:
    """One row for a trigger trained with several seeds: the mean over the seeds (see :func:`_seed_mean`),
    the spread (min, max and standard deviation of the LQG cost over the seeds) and per-seed statistics."""
    seeds = []
    for trigger, res in zip(triggers, results):
        meta = getattr(trigger, "metadata", None) or {}
        path = getattr(trigger, "path", None)
        seeds.append(
            {
                "seed": meta.get("settings", {}).get("seed"),
                "model": None if path is None else str(path),
                "lqg_cost": res.lqg_cost,
                "lqg_cost_ci": res.ci["lqg_cost"],
                "reliability": res.reliability,
                "reliability_ci": res.ci["reliability"],
                "event_rate": res.event_rate,
            }
        )
    costs = [r["lqg_cost"] for r in seeds]
    spread = f"min {min(costs):.3f}, max {max(costs):.3f}, std {np.std(costs, ddof=1):.3f} over seeds"
    note = f"learned (deterministic policy), mean of {len(seeds)} training seeds; ± is the 95% CI of that mean"
    return Row(f"{name} ({len(seeds)} seeds)", spread, _seed_mean(results), note=note, seeds=seeds)


@dataclass
class Comparison:
    config: NetworkConfig
    rows: list[Row]
    sweep: list[dict[str, float]] = field(default_factory=list)
    analytic_curve: list[dict[str, float]] = field(default_factory=list)
    best_delta: Any = None
    learned: dict[str, Any] = field(default_factory=dict)
    budget: Budget | None = None
    seed: int | None = None

    def budget_text(self) -> str:
        """The evaluation budget in words (every table says which budget its numbers are from)."""
        if self.budget is None:
            return ""
        b = self.budget
        return (
            f"Every row: {b.n_networks} networks x {b.n_periods} periods after {b.burn_in} burn-in periods, "
            f"seed {self.seed}; 95% confidence half-widths from batch means over the networks."
        )


def _evaluate(
    config: NetworkConfig, trigger: Callable, budget: Budget, seed: int, search: bool = False, progress: bool = False
) -> SimulationResult:
    if search:
        return simulate(
            config,
            trigger,
            n_networks=budget.search_networks,
            n_periods=budget.search_periods,
            seed=seed,
            burn_in=budget.burn_in,
        )
    return simulate(
        config,
        trigger,
        n_networks=budget.n_networks,
        n_periods=budget.n_periods,
        seed=seed,
        burn_in=budget.burn_in,
        progress=progress,
    )


def _best_by_simulation(
    config: NetworkConfig, make: Callable[[Any], Callable], values: Sequence[Any], budget: Budget, seed: int
) -> Any:
    costs = [_evaluate(config, make(v), budget, seed, search=True).lqg_cost for v in values]
    return values[int(np.nanargmin(costs))]


def _threshold_sweep(
    config: NetworkConfig, budget: Budget, seed: int, tick: Callable[[], None] | None = None
) -> tuple[list[dict[str, float]], list[dict[str, float]]]:
    """Simulated points (search budget, with CIs) and the analytic curve against Delta."""
    sw = threshold_sweep(
        config,
        budget.sweep,
        analysis_deltas=budget.analytic_sweep,
        analysis_at_simulated=False,
        n_networks=budget.search_networks,
        n_periods=budget.search_periods,
        burn_in=budget.burn_in,
        seed=seed,
        tick=tick,
    )
    return sw.simulation, sw.analysis


#: Name of the centralized reference row (the last row; a dashed black line in the plot).
CENTRALIZED = "centralized (reference, not decentralized)"

#: Name of the error splitting row (synchronous networks only) and what the rule does.
SPLITTING = "error splitting (tuned)"
SPLITTING_NOTE = (
    "priority log(c/first)/log(ratio) for the error cost c = eps' G eps > Delta, served by window splitting "
    "(highest first, no scheduler); after a failure a loop contends with probability retry"
)


def splitting_params(rule: Any) -> str:
    """The parameters column of an :class:`~ebenv.triggers.ErrorSplitting` row."""
    text = f"first={rule.first:.2f}, ratio={rule.ratio:.3f}, retry={rule.retry:.2f}"
    return text + (f", Delta={rule.delta:.2f}" if rule.delta else "")


def _ack_rows(
    config: NetworkConfig, budget: Budget, seed: int, add: Callable[..., None], tick: Callable[[], None]
) -> None:
    """The ACK-informed baselines: the error threshold (constant; per delay with ``per_memory``),
    the tuned error persistence rule and (synchronous networks) the tuned error splitting rule.
    They are tuned on seed ``seed + 1`` with the search budget and evaluated, like every row,
    on ``seed``."""
    from ebenv.analysis import analyze
    from ebenv.baselines import tune_error_persistence, tune_error_splitting, tune_error_threshold

    search = {
        "n_networks": budget.search_networks,
        "n_periods": budget.search_periods,
        "burn_in": budget.burn_in,
        "seed": seed + 1,
    }
    # the full budget optimises the constant threshold as the paper's one (analysis, here with
    # unlimited memory, confirmed by simulation); the quick budget by simulation alone
    method = "analysis" if budget.per_memory else "simulation"
    ack = tune_error_threshold(config, method=method, grid=budget.sweep, **search)
    tick()
    cfg_inf, thr = ack.trigger.analysis_equivalent(config)
    add(
        "ACK-error threshold",
        f"Delta={ack.trigger.delta:.3f}",
        ack.trigger,
        analytic=analyze(cfg_inf, trigger=thr, mc_paths=4000) if method == "analysis" else None,
        note=f"event when |x - xhat_(k|k-1)|^2 > Delta; {ack.describe()}",
    )
    if budget.per_memory:
        per = tune_error_threshold(config, method="simulation", per_delay=True, grid=(ack.trigger.delta,), **search)
        tick()
        add(
            "ACK-error threshold per delay",
            "Delta=(" + ", ".join(f"{d:.2f}" for d in np.atleast_1d(per.trigger.delta)) + ") for d = 0, >= 1",
            per.trigger,
            note=f"one threshold for d_(k-1) = 0 and one for longer delays; {per.describe()}",
        )
    rule = tune_error_persistence(config, **search)
    tick()
    t = rule.trigger
    add(
        "error persistence (tuned)",
        f"Delta={t.delta:.2f}, p_max={t.p_max:.2f}, e_sat={t.e_sat:.1f}, busy_gain={t.busy_gain:.2f}",
        t,
        note=f"p = p_max min(1, sqrt(e^2/e_sat)) (1 - busy_gain busy) when e^2 > Delta; {rule.describe()}",
    )
    if config.channel.synchronous:  # priority access needs a common slot grid
        split = tune_error_splitting(config, **search)
        tick()
        add(SPLITTING, splitting_params(split.trigger), split.trigger, note=f"{SPLITTING_NOTE}; {split.describe()}")


@thread_limit()
def compare(
    config: NetworkConfig,
    learned: Mapping[str, Callable | Sequence[Callable]] | None = None,
    *,
    budget: Budget | None = None,
    seed: int = 0,
    progress: bool = False,
) -> Comparison:
    """Evaluate every baseline and the ``learned`` triggers (name -> trigger) on ``config``.

    A ``learned`` value may be a list of triggers (the same method trained with several seeds):
    each is evaluated with the same seed and budget, and they make one row, ``"NAME (n seeds)"``,
    with the mean over the seeds, their spread and per-seed statistics (:func:`seed_row`).
    """
    from ebenv.analysis import analyze, optimize_threshold

    budget = budget or Budget()
    groups = {k: list(v) if isinstance(v, list | tuple) else [v] for k, v in dict(learned or {}).items()}
    for name, members in groups.items():
        if not members or not all(callable(t) for t in members):
            raise InvalidInputError(f"learned[{name!r}] must be a trigger or a non-empty list of triggers")
    learned = {k: v[0] for k, v in groups.items()}  # the first seed of a group is the one plotted
    bar = None
    if progress:
        from tqdm.auto import tqdm

        fixed = 18 if config.channel.synchronous else 16  # the baselines' ticks (tuning and row)
        total = fixed + sum(map(len, groups.values())) + len(budget.sweep) + budget.analytic_sweep
        bar = tqdm(total=total, desc="compare", unit="policy")

    def tick() -> None:
        if bar is not None:
            bar.update(1)

    rows: list[Row] = []

    def add(name: str, params: str, trigger: Callable, analytic: Any = None, note: str = "") -> None:
        rows.append(Row(name, params, _evaluate(config, trigger, budget, seed), analytic, note))
        tick()

    slots = (config.memory or 1) + 1

    def coin(p: float) -> Any:  # a memoryless Bernoulli trigger, as the chain models it
        return analyze(config, trigger=EventProbability([p] * slots))

    add(
        "never",
        "",
        Never(),
        analytic=analyze(config, trigger=Never()),
        note="open loop: the analytic cost is infinite when A is not stable (the simulated one grows with time)",
    )
    add("always", "", Always(), analytic=coin(1.0))
    period = _best_by_simulation(config, lambda k: Periodic(k, stagger=True), budget.periods, budget, seed)
    tick()
    add(
        "periodic",
        f"period={period}, staggered",
        Periodic(period, stagger=True),
        note=f"best of periods {list(budget.periods)}; loop j sends at k = j mod period",
    )
    prob = _best_by_simulation(config, Random, budget.probabilities, budget, seed)
    tick()
    add("random", f"p={prob:g}", Random(prob), analytic=coin(prob), note="best Bernoulli probability")
    best = optimize_threshold(config, "lqg_cost", grid=9 if budget.per_memory else 5)
    tick()
    # confirm the analytic optimum by simulation among its neighbours
    candidates = [max(0.0, best.delta - 0.25), best.delta, best.delta + 0.25]
    delta = _best_by_simulation(config, Threshold, candidates, budget, seed)
    note = "analytic optimum" + ("" if delta == best.delta else f" {best.delta:.3f}, simulation preferred {delta:.3f}")
    add(
        "threshold",
        f"Delta={delta:.3f}",
        Threshold(delta),
        analytic=analyze(config, trigger=Threshold(delta)),
        note=note,
    )
    if budget.per_memory:
        per = optimize_threshold(config, "lqg_cost", per_memory=True, grid=9)
        tick()
        add(
            "threshold per memory",
            "Delta=(" + ", ".join(f"{d:.2f}" for d in per.delta) + ")",
            Threshold(per.delta),
            analytic=per.analysis,
            note="analytic optimum, one threshold per m",
        )
    _ack_rows(config, budget, seed, add, tick)
    for name, members in groups.items():
        if len(members) == 1:
            add(name, "", members[0], note="learned (deterministic policy)")
            continue
        results = []
        for trigger in members:
            results.append(_evaluate(config, trigger, budget, seed))
            tick()
        rows.append(seed_row(name, members, results))
    if config.channel.synchronous:
        add(
            CENTRALIZED,
            f"min(R, M) = {min(config.channel.R, config.M)} dedicated slot(s) a period",
            CentralizedScheduler(config),
            note="REFERENCE, not a decentralized policy: each period the loops with the largest eps' G eps "
            "(G = L'(B'PB + Q2)L) get one collision-free slot each",
        )
    sweep, curve = _threshold_sweep(config, budget, seed, tick)
    if bar is not None:
        bar.close()
    return Comparison(config, rows, sweep, curve, best_delta=delta, learned=learned, budget=budget, seed=seed)


# --------------------------------------------------------------------------- outputs


def _with_ci(value: float, half: float, digits: int) -> str:
    """A table cell ``value ± half``; an infinite cost (a diverged loop) reads ``inf (diverged)``
    and an undefined half-width is left out, so no cell shows a bare ``nan``."""
    if not math.isfinite(value):
        return "inf (diverged)" if value == math.inf else "undefined"
    if not math.isfinite(half):
        return f"{value:.{digits}f}"
    return f"{value:.{digits}f} ± {half:.{digits}f}"


def markdown_table(comp: Comparison) -> str:
    lines = [
        "| policy | parameters | LQG cost ± 95% CI | reliability ± 95% CI | event rate ± 95% CI | mean delay "
        "| analytic cost | analytic reliability |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in comp.rows:
        r = row.record()
        ac = "" if r["analytic_lqg_cost"] is None else f"{r['analytic_lqg_cost']:.3f}"
        ar = "" if r["analytic_reliability"] is None else f"{r['analytic_reliability']:.4f}"
        lines.append(
            f"| {r['policy']} | {r['params']} | {_with_ci(r['lqg_cost'], r['lqg_cost_ci'], 3)} "
            f"| {_with_ci(r['reliability'], r['reliability_ci'], 4)} "
            f"| {_with_ci(r['event_rate'], r['event_rate_ci'], 3)} | {r['mean_delay']:.2f} | {ac} | {ar} |"
        )
    for row in comp.rows:
        if row.seeds:
            each = (f"seed {r['seed']}: {_with_ci(r['lqg_cost'], r['lqg_cost_ci'], 3)}" for r in row.seeds)
            lines += ["", f"{row.name}, LQG cost per seed: " + "; ".join(each)]
    if any(row.name == CENTRALIZED for row in comp.rows):
        lines += ["", f"*{CENTRALIZED}*: a lower reference line, not a policy the sensors could run on their own."]
    elif not comp.config.channel.synchronous:
        lines += [
            "",
            "No centralized reference row: its schedule of dedicated slots needs a synchronous network. "
            "No error splitting row either: its splitting window needs the loops' slots aligned.",
        ]
    if comp.budget is not None:
        lines += ["", comp.budget_text()]
    return "\n".join(lines)


def _plots(comp: Comparison, rs: ResultSet) -> list[Path]:
    """Stage the cost/reliability figure and, with a learned policy, its P(transmit) map."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written: list[Path] = []
    fig, ax_rel, ax_cost = threshold_panels(comp.sweep, comp.analytic_curve, label="threshold, ", figsize=(11, 5))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"][2:]
    lines = [r for r in comp.rows if r.name not in ("never", "always", "threshold", CENTRALIZED)]
    for row, colour in zip(lines, colours * 3):
        for ax, key in ((ax_cost, "lqg_cost"), (ax_rel, "reliability")):
            ax.axhline(getattr(row.sim, key), color=colour, ls="--", lw=1.2, label=f"{row.name} {row.params}".strip())
    for row in (r for r in comp.rows if r.name == CENTRALIZED):  # the lower reference line
        for ax, key in ((ax_cost, "lqg_cost"), (ax_rel, "reliability")):
            ax.axhline(getattr(row.sim, key), color="black", ls=(0, (6, 3)), lw=1.6, label=row.name)
    ax_cost.set_title(f"LQG cost, M = {comp.config.M}, R = {comp.config.channel.R}")
    ax_rel.set_title("reliability")
    handles, labels = ax_rel.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    written += rs.save_figure(fig, "cost_vs_threshold", dpi=120)

    if comp.learned:
        name, trigger = next(iter(comp.learned.items()))
        if hasattr(trigger, "transmit_probability"):
            written += _policy_plot(comp, name, trigger, rs, plt)
    return written


def _policy_plot(comp: Comparison, name: str, trigger: Any, rs: ResultSet, plt: Any) -> list[Path]:
    """P(transmit) of the learned policy against prediction error and delay, beside the threshold."""
    from ebenv.core.engine import NetworkEngine

    spec = NetworkEngine(comp.config, 1).spec
    errors = np.linspace(-4.0, 4.0, 161)
    delays = np.arange(0, 11)
    obs = np.zeros((len(delays), len(errors), spec.size), dtype=np.float32)
    obs[..., spec.pred_error.start] = errors[None, :]
    obs[..., spec.est_error.start] = errors[None, :]
    obs[..., spec.delay] = (np.minimum(delays, spec.delay_cap) / spec.delay_cap)[:, None]
    obs[..., spec.outcome] = np.where(delays == 0, 1.0, -1.0)[:, None]
    obs[..., spec.busy] = 0.6
    prob = trigger.transmit_probability(obs)
    thresholds = float(comp.best_delta)
    fig, (ax_l, ax_t) = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    im = ax_l.imshow(
        prob,
        origin="lower",
        aspect="auto",
        extent=(errors[0], errors[-1], -0.5, delays[-1] + 0.5),
        vmin=0,
        vmax=1,
        cmap="viridis",
    )
    fig.colorbar(im, ax=ax_l, label="P(transmit)")
    ax_l.set_title(f"{name}: P(transmit)")
    ax_l.set_xlabel("prediction error x - xhat_F (estimation error set equal)")
    ax_l.set_ylabel("delay since the last delivery (periods)")
    region = (errors[None, :] ** 2 > thresholds).astype(float) * np.ones((len(delays), 1))
    ax_t.imshow(
        region,
        origin="lower",
        aspect="auto",
        extent=(errors[0], errors[-1], -0.5, delays[-1] + 0.5),
        vmin=0,
        vmax=1,
        cmap="viridis",
    )
    ax_t.set_title(f"best constant threshold, Delta = {thresholds:.2f}: event region")
    ax_t.set_xlabel("prediction error x - xhat_F")
    fig.tight_layout()
    return rs.save_figure(fig, "learned_policy", dpi=120)


def results_payload(comp: Comparison) -> dict[str, Any]:
    """What ``results.json`` holds: the network, every row, the sweep and the evaluation size."""
    first = comp.rows[0].sim
    return {
        "config": comp.config.to_dict(),
        "rows": [r.record() for r in comp.rows],
        "sweep": comp.sweep,
        "analytic_curve": comp.analytic_curve,
        "best_delta": comp.best_delta,
        "evaluation": {"n_networks": first.n_networks, "n_periods": first.n_periods, "seed": first.seed},
    }


def write_outputs(comp: Comparison, out_dir: str | Path, plots: bool = True) -> dict[str, Path]:
    """Write ``table.md``, ``results.csv``, ``results.json`` and the plots (PNG and SVG) as one set.

    The files are staged and renamed into place together (:func:`ebenv.outputs.result_set`):
    a fault or Ctrl-C in the middle leaves the previous result in ``out_dir`` whole. JSON is
    strict (``inf`` as ``"inf"``, ``nan`` as ``null``). Returns the final paths by kind/name.
    """
    with result_set(out_dir) as rs:
        paths = {
            "table": rs.write_text("table.md", markdown_table(comp) + "\n"),
            "csv": rs.write_csv("results.csv", [r.record() for r in comp.rows]),
            "json": rs.write_json("results.json", results_payload(comp)),
        }
        if plots:
            for p in _plots(comp, rs):
                paths[p.name] = p
    return paths
