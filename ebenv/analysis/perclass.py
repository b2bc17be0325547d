"""Per-class quantities after the fixed point: delays, stability verdicts, LQG costs.

Every function takes the per-class delivery probabilities ``c`` ``(B, K)`` of the network
solve and the class layout (:mod:`~ebenv.analysis.classes`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.polynomial import chebyshev

from ebenv.analysis import chain
from ebenv.analysis.classes import Classes, Groups
from ebenv.analysis.events import EventModel, ProbabilityModel
from ebenv.analysis.network import NetworkSolution
from ebenv.analysis.stability import Stability

__all__ = ["ClassQuantities", "class_costs", "class_quantities", "class_stability", "unstable_mask"]


@dataclass(frozen=True)
class ClassQuantities:
    """What :func:`class_quantities` computes per class ``(B, K, ...)``.

    Attributes:
        delay_pmf, interdelivery_pmf: ``(B, K, delay_len)``.
        mean_delay: ``(B, K)``.
        verdicts: stability verdict per used class ``(b, k)``, or ``None`` (not judged).
        cost: LQG cost ``(B, K)`` (``inf`` where unstable), or ``None`` (not computed).
    """

    delay_pmf: np.ndarray
    interdelivery_pmf: np.ndarray
    mean_delay: np.ndarray
    verdicts: dict[tuple[int, int], Stability] | None
    cost: np.ndarray | None


def class_stability(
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


def unstable_mask(verdicts: dict[tuple[int, int], Stability] | None, B: int, K: int) -> np.ndarray:
    """``(B, K)``: True where a used class is unstable."""
    mask = np.zeros((B, K), dtype=bool)
    for (b, k), v in (verdicts or {}).items():
        mask[b, k] = not v.stable
    return mask


def class_costs(model: EventModel, c: np.ndarray, nodes: int = 7) -> np.ndarray:
    """LQG cost of ``model`` at every delivery probability of ``c``.

    Few distinct values are computed directly; many (offset averages) by a Chebyshev
    interpolant of ``log(cost - tr(PW))`` on ``[min c, max c]`` through ``nodes`` exact values.
    """
    keys = np.round(np.asarray(c, dtype=np.float64), 12)
    distinct = np.unique(keys)
    if distinct.size <= nodes + 1 or isinstance(model, ProbabilityModel):
        table = {float(k): model.lqg_cost(float(k)) for k in distinct}
        return np.array([table[float(k)] for k in keys])
    lo, hi = float(distinct[0]), float(distinct[-1])
    x = np.cos(np.pi * (np.arange(nodes) + 0.5) / nodes)
    base = model.lqg_cost(hi) - model.error_moment(hi)
    vals = np.array([model.error_moment(lo + (hi - lo) * (0.5 + 0.5 * t)) for t in x])
    if not np.all(np.isfinite(vals)) or np.any(vals <= 0):
        return np.array([model.lqg_cost(float(k)) for k in keys])
    coef = chebyshev.chebfit(x, np.log(vals), nodes - 1)
    t = 2.0 * (keys - lo) / (hi - lo) - 1.0
    return base + np.exp(chebyshev.chebval(t, coef))


def class_quantities(
    sol: NetworkSolution, groups: Groups, classes: Classes, *, delay_len: int, judge: bool, with_cost: bool
) -> ClassQuantities:
    """Delay distributions of every class; stability verdicts (``judge``: the models fix
    ``lambda_F``) and LQG costs (``with_cost``), an unstable class costing ``inf``."""
    c = sol.c  # (B, K)
    g_all = sol.event_probs  # (B, K, F+1)
    pmf = chain.delay_pmf(g_all, c, delay_len)
    inter = chain.interdelivery_pmf(g_all, c, delay_len)
    with np.errstate(invalid="ignore"):
        mdelay = chain.mean_delay(g_all, c)
    counts, class_model = classes.counts, classes.class_model
    verdicts = class_stability(groups.models, class_model, c, counts) if judge else None
    cost = None
    if with_cost:
        B, K = counts.shape
        cost = np.zeros((B, K))
        for u, model in enumerate(groups.models):
            cols = (class_model[None, :] == u) & (counts > 0)
            if np.any(cols):
                cost[cols] = class_costs(model, c[cols])
        # an interpolated cost is finite between its nodes: the verdict has the last word
        cost = np.where(unstable_mask(verdicts, B, K), np.inf, cost)
    return ClassQuantities(pmf, inter, mdelay, verdicts, cost)
