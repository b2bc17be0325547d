"""What every event model provides, and the pieces they share.

An event model turns a loop's trigger into what the per-loop chain and the LQG cost need,
given the loop's delivery probability ``c = P(delivery | event)`` (Bianchi's assumption:
every event is delivered independently with the same probability):

* :meth:`EventModel.event_probs` -- ``g[..., m] = P(event | m)``, ``m = 0..F``;
* :meth:`EventModel.error_moment` -- the stationary ``E[xtilde' M xtilde]``;
* :meth:`EventModel.lqg_cost` -- ``tr(P W) + E[xtilde' M xtilde]``;
* :meth:`EventModel.stability` -- the mean-square stability verdict.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ebenv.analysis.stability import Stability
from ebenv.config import LoopConfig
from ebenv.control import lqr
from ebenv.errors import InvalidInputError

__all__ = ["EventModel", "error_weight", "thresholds_per_memory"]


def error_weight(loop: LoopConfig) -> np.ndarray:
    """``M = L'(B'PB + Q2)L``: the LQG cost is ``tr(P W) + E[xtilde' M xtilde]`` (separation)."""
    P, L = lqr(loop)
    S = loop.B.T @ P @ loop.B + loop.Q2
    return L.T @ S @ L


def thresholds_per_memory(values: float | Sequence[float], F: int) -> np.ndarray:
    """Thresholds for ``m = 0..F`` (the last given value repeats, as in ``Threshold``).

    Raises:
        ValueError: empty, non-finite or negative thresholds.
    """
    vals = np.atleast_1d(np.asarray(values, dtype=np.float64)).ravel()
    if vals.size == 0 or np.any(~np.isfinite(vals)) or np.any(vals < 0):
        raise InvalidInputError(f"thresholds must be finite and >= 0, got {vals.tolist()}")
    return vals[np.minimum(np.arange(F + 1), vals.size - 1)]


class EventModel:
    """Base class of the event models: ``loop``, ``F``, :meth:`event_probs`,
    :meth:`error_moment`, :meth:`stability` (subclasses) and :meth:`lqg_cost` (from them).

    All take ``c`` clipped to ``[0, 1]``; :meth:`event_probs` accepts an array of any shape.
    """

    #: the loop modelled
    loop: LoopConfig
    #: memory of the chain: :meth:`event_probs` returns ``F + 1`` values
    F: int
    #: standard errors of the last event probabilities (Monte Carlo), else ``None``
    event_probs_se: np.ndarray | None = None

    def event_probs(self, c: np.ndarray | float) -> np.ndarray:
        """``g[..., m] = P(event | m)`` for delivery probability ``c``: shape ``c.shape + (F+1,)``."""
        raise NotImplementedError

    def error_moment(self, c: float) -> float:
        """Stationary ``E[xtilde_k' M xtilde_k]`` (``M`` from :func:`error_weight`), ``inf`` if unbounded."""
        raise NotImplementedError

    def lqg_cost(self, c: float) -> float:
        """Stationary mean stage cost ``tr(P W) + E[xtilde' M xtilde]`` (``inf`` if unstable)."""
        return float(np.trace(lqr(self.loop)[0] @ self.loop.W)) + self.error_moment(c)

    def stability(self, c: float) -> Stability:
        """Mean-square stability of the loop at delivery probability ``c``:
        ``rho(A)^2 lambda_F < 1`` (:mod:`~ebenv.analysis.stability`)."""
        raise NotImplementedError
