"""The exact steady state of a static schedule of dedicated slots (``RoundRobin``).

A static schedule fixes, for every period ``c`` of its cycle of ``C`` periods and every slot
``r``, the loop that owns the slot (:attr:`ebenv.triggers.AnalysisModel.schedule`). The owner
transmits there with probability 1 unless its packet of the period was already delivered in
an earlier slot; no slot ever collides, so the loops are independent and there is no
fixed point to solve. With ``q = p_loss`` a loop owning ``a_c`` slots of period ``c`` is
delivered with probability ``pi_c = 1 - q^(a_c)``, independently of its state.

Cost. With ``G = L' (B' P B + Q2) L`` the LQG stage cost averages to
``tr(P W) + E[xtilde' G xtilde]`` (completing the square of ``x' Q1 x + u' Q2 u`` with the
DARE solution ``P``, ``u = -L xhat_(k|k)``, ``xtilde = x - xhat_(k|k)``). A delivery is
independent of the error, so the prior and posterior error covariances follow the cycle
exactly:

``S+_c = (1 - pi_c) S-_c``,   ``S-_(c+1) = A S+_c A' + W``,

whose periodic solution is one Lyapunov equation over the cycle: ``S-_0 = alpha Phi S-_0 Phi'
+ K`` with ``alpha = prod_c (1 - pi_c)``, ``Phi = A^C`` and ``K`` the cycle's propagation from
``S-_0 = 0``. It exists iff ``alpha rho(A)^(2C) < 1`` (the loop is mean-square stable); the
cost is ``tr(P W) + (1/C) sum_c tr(G S+_c)``, ``inf`` otherwise.

For the paper's scalar integrators (``A = B = W = Q1 = 1``, ``Q2 = 0``: ``P = G = 1``) served
once every ``h`` periods without loss, ``S+`` runs through ``0, 1, .., h - 1``, so the cost is
``1 + (h - 1) / 2``; the plain round robin has ``h = M / R`` when ``R`` divides ``M``.

Delays. The periods since the last delivery at phase ``c`` are ``z`` with probability
``pi_(c-z) prod_(i<z) (1 - pi_(c-i))``, from which the delay distribution, the memory-indexed
event probabilities (an event is a period in which the loop owns a slot) and the times
between deliveries follow.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import solve_discrete_lyapunov

from ebenv.config import NetworkConfig
from ebenv.control import lqr
from ebenv.errors import InvalidInputError

__all__ = ["analyze_schedule", "schedule_table"]

#: the probability mass beyond which a delay series is cut (the rest goes to the last bin)
_TAIL = 1e-15


def schedule_table(trigger: object) -> np.ndarray | None:
    """The ``(C, R)`` owner table of a static-schedule trigger, ``None`` for any other trigger."""
    model_of = getattr(trigger, "analysis_model", None)
    if model_of is None:
        return None
    try:
        model = model_of()
    except InvalidInputError:
        return None
    if getattr(model, "kind", None) != "schedule":
        return None
    return np.asarray(model.schedule, dtype=np.int64)


def _series(pi: np.ndarray, start: int, length: int, offset: int) -> np.ndarray:
    """``P(first delivery looking back/forward from ``start`` is ``z`` steps away)``, ``z = offset
    ..``: ``pi`` over the cycle, walked with step -1 (``offset = 0``: the delay) or +1
    (``offset = 1``: the time to the next delivery); ``length`` terms, the last one the tail."""
    C = len(pi)
    out = np.zeros(length)
    survive = 1.0
    step = -1 if offset == 0 else 1
    for z in range(length - 1):
        p = pi[(start + step * (z + offset)) % C]
        out[z] = survive * p
        survive *= 1.0 - p
    out[-1] = survive
    return out


def _mean_gap(pi: np.ndarray, start: int, offset: int) -> float:
    """The mean of :func:`_series` without truncation (``inf`` if it never ends)."""
    C = len(pi)
    alpha = float(np.prod(1.0 - pi))
    if alpha >= 1.0:
        return math.inf
    cycles = 1 if alpha <= 0.0 else math.ceil(math.log(_TAIL) / math.log(alpha)) + 1
    n = C * min(cycles, 10**6 // max(C, 1) + 1)
    probs = _series(pi, start, n + 1, offset)[:-1]
    return float(np.dot(np.arange(offset, offset + n), probs))


def analyze_schedule(config: NetworkConfig, table: np.ndarray, *, delay_len: int = 51, lqg: bool = True):  # noqa: ANN201
    """:class:`~ebenv.analysis.api.AnalysisResult` of the static schedule ``table`` on ``config``
    (see the module docstring): exact, no fixed point (``converged``, 0 iterations).

    ``busy_prob`` is 0 (dedicated slots never collide); ``tx_prob_per_loop[j, r]`` is the
    probability that loop ``j`` transmits in slot ``r`` of a period; ``extra`` holds
    ``"deliveries_per_period"`` and ``"slot_outcomes"`` (delivered, collided, lost, idle
    fractions of the slots), the analytic counterparts of the simulation's.

    Raises:
        InvalidInputError: an asynchronous network, or a table of another shape than ``(C, R)``
            with loops outside ``-1 .. M - 1``.
    """
    from ebenv.analysis.api import AnalysisResult

    ch = config.channel
    if not ch.synchronous:
        raise InvalidInputError("a static schedule of dedicated slots needs a synchronous network (channel.T unset)")
    table = np.asarray(table, dtype=np.int64)
    M, R = config.M, ch.R
    if table.ndim != 2 or table.shape[1] != R or table.shape[0] < 1 or table.min() < -1 or table.max() >= M:
        raise InvalidInputError(
            f"schedule must be a (C, R = {R}) table of loops in -1 .. {M - 1}, got {table.tolist()}"
        )
    C = table.shape[0]
    q = float(ch.p_loss)
    F = config.memory if config.memory is not None else 8
    owned = np.stack([(table == j).sum(axis=1) for j in range(M)])  # (M, C) slots owned per period
    pi = 1.0 - q**owned  # (M, C) delivery probabilities (0 where nothing is owned)
    pi[owned == 0] = 0.0
    tx = np.zeros((M, R))
    slots = np.zeros(4)  # delivered, collided, lost, idle
    for c in range(C):
        seen = np.zeros(M, dtype=np.int64)
        for r in range(R):
            j = table[c, r]
            if j < 0:
                slots[3] += 1.0
                continue
            p_tx = q ** seen[j]
            seen[j] += 1
            tx[j, r] += p_tx
            slots += (p_tx * (1.0 - q), 0.0, p_tx * q, 1.0 - p_tx)
    tx /= C
    slots /= C * R
    reliability = pi.mean(axis=1)
    event_rate = (owned > 0).mean(axis=1)
    delivery = np.divide(reliability, event_rate, out=np.zeros(M), where=event_rate > 0)

    delay_pmf = np.zeros((M, delay_len))
    inter = np.zeros((M, delay_len))
    mean_delay = np.zeros(M)
    event_prob = np.full((M, F + 1), np.nan)
    pooled = np.zeros((F + 1, 2))  # samples and events by memory index, over the loops
    costs = np.full(M, np.nan) if lqg else None
    stable = np.ones(M, dtype=bool)
    reasons: list[str | None] = [None] * M
    for j, loop in enumerate(config.loops):
        per_phase = np.stack([_series(pi[j], c, max(delay_len, F + 2), 0) for c in range(C)])  # P(d at phase c)
        delay_pmf[j, : delay_len - 1] = per_phase[:, : delay_len - 1].mean(axis=0)
        delay_pmf[j, -1] = 1.0 - delay_pmf[j, : delay_len - 1].sum()
        mean_delay[j] = float(np.mean([_mean_gap(pi[j], c, 0) for c in range(C)]))
        # events by memory index m = min(d_(k-1), F): d_(k-1) is the delay at the phase before
        joint = np.zeros((F + 1, 2))
        for c in range(C):
            prev = per_phase[(c - 1) % C]
            by_m = np.append(prev[:F], 1.0 - prev[:F].sum())
            joint[:, 0] += by_m
            joint[:, 1] += by_m * (owned[j, c] > 0)
        pooled += joint
        event_prob[j] = np.where(joint[:, 0] > 1e-300, joint[:, 1] / np.maximum(joint[:, 0], 1e-300), np.nan)
        weight = pi[j].sum()
        if weight > 0:
            for c in range(C):
                if pi[j, c] > 0:
                    gap = _series(pi[j], c, delay_len - 1, 1)  # gaps 1 .. delay_len - 1 (the tail last)
                    inter[j, 1:] += pi[j, c] * gap
            inter[j] /= weight
        A, W = loop.A, loop.W
        alpha = float(np.prod(1.0 - pi[j]))
        rho = float(np.max(np.abs(np.linalg.eigvals(A))))
        growth = alpha * rho ** (2 * C)
        if growth >= 1.0:
            stable[j] = False
            reasons[j] = (
                f"prod(1 - pi) rho(A)^(2C) = {alpha:g} * {rho:g}^{2 * C} >= 1: the schedule serves loop {j} "
                "too rarely (or never) for its plant"
            )
        if costs is None:
            continue
        if not stable[j]:
            costs[j] = math.inf
            continue
        P, L = lqr(loop)
        G = L.T @ (loop.B.T @ P @ loop.B + loop.Q2) @ L
        K = np.zeros_like(A)  # the cycle's propagation from S-_0 = 0
        for c in range(C):
            K = A @ ((1.0 - pi[j, c]) * K) @ A.T + W
        Phi = np.linalg.matrix_power(A, C)
        S = K if alpha == 0.0 else solve_discrete_lyapunov(math.sqrt(alpha) * Phi, K)
        total = 0.0
        for c in range(C):
            post = (1.0 - pi[j, c]) * S
            total += float(np.trace(G @ post))
            S = A @ post @ A.T + W
        costs[j] = float(np.trace(P @ W)) + total / C
    lqg_cost = None if costs is None else (math.inf if np.isinf(costs).any() else float(costs.mean()))
    return AnalysisResult(
        reliability=float(reliability.mean()),
        reliability_per_loop=reliability,
        busy_prob=np.zeros(R),
        busy_prob_per_loop=np.zeros((M, R)),
        tx_prob=tx.mean(axis=0),
        tx_prob_per_loop=tx,
        event_prob=np.where(pooled[:, 0] > 1e-300, pooled[:, 1] / np.maximum(pooled[:, 0], 1e-300), np.nan),
        event_prob_per_loop=event_prob,
        delivery_prob=float(reliability.sum() / event_rate.sum()) if event_rate.sum() > 0 else 0.0,
        delivery_prob_per_loop=delivery,
        event_rate=float(event_rate.mean()),
        event_rate_per_loop=event_rate,
        delay_pmf=delay_pmf.mean(axis=0),
        delay_pmf_per_loop=delay_pmf,
        interdelivery_pmf=inter.mean(axis=0),
        mean_delay=float(mean_delay.mean()),
        mean_delay_per_loop=mean_delay,
        lqg_cost=lqg_cost,
        lqg_cost_per_loop=costs,
        converged=True,
        iterations=0,
        residual=0.0,
        mode="sync",
        memory=F,
        stable_per_loop=stable,
        stable=bool(stable.all()),
        stability_reason_per_loop=reasons,
        extra={
            "model": "static schedule (exact, no contention)",
            "contention": "none",
            "cycle_periods": C,
            "deliveries_per_period": float(reliability.sum()),
            "slot_outcomes": slots,
        },
    )
