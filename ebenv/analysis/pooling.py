"""Per-class results pooled to loops and to the network.

A loop's value is the expectation over the classes it may be in (its weight on class
``(b, k)``: the problem's weight times the share of its group in that class); network values
pool the loops the way the simulator does (ratios of expected counts).
"""

from __future__ import annotations

import numpy as np

from ebenv.analysis.classes import Classes, Groups
from ebenv.analysis.stability import Stability

__all__ = ["loop_stability", "loop_weights", "ratio", "weighted_sum"]


def loop_weights(groups: Groups, classes: Classes) -> np.ndarray:
    """``(M, B, K)``: the weight of class ``(b, k)`` for loop ``j`` (each row sums to 1)."""
    B, K = classes.counts.shape
    M = groups.model_index.size
    W_loop = np.zeros((M, B, K))
    if classes.loop_class is not None:
        W_loop[np.arange(M), 0, classes.loop_class] = 1.0
        return W_loop
    for j in range(M):
        u = groups.model_index[j]
        cols = classes.class_model == u
        W_loop[j][:, cols] = classes.weights[:, None] * classes.counts[:, cols] / groups.sizes[u]
    return W_loop


def weighted_sum(weights: np.ndarray, x: np.ndarray) -> np.ndarray:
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


def ratio(x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
    """``x / y`` elementwise, 0 where ``y <= 0``."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(y > 0, x / np.where(y > 0, y, 1.0), 0.0)


def loop_stability(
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
