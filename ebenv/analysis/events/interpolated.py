"""A wrapper that replaces a model's event probabilities by a Chebyshev interpolant in ``c``."""

from __future__ import annotations

import numpy as np
from numpy.polynomial import chebyshev

from ebenv.analysis.events.base import EventModel
from ebenv.analysis.stability import Stability

__all__ = ["InterpolatedModel"]


class InterpolatedModel(EventModel):
    """A model whose event probabilities are a Chebyshev interpolant in ``c`` on ``[0, 1]``.

    The event probabilities of a threshold trigger are analytic in ``c``; with ``nodes = 9``
    the interpolant of :class:`GridModel` agrees with it to about ``1e-6`` for ``c > 0.05``. The error moment
    is not interpolated (it has a ``1/c`` singularity at 0): it is computed by the wrapped
    model and memoised.
    """

    def __init__(self, model: EventModel, nodes: int = 9) -> None:
        self.model = model
        self.loop = model.loop
        self.F = model.F
        x = np.cos(np.pi * (np.arange(nodes) + 0.5) / nodes)
        g = model.event_probs(0.5 + 0.5 * x)
        self.event_probs_se = model.event_probs_se
        self._coef = chebyshev.chebfit(x, g, nodes - 1)
        self._moments: dict[float, float] = {}

    def event_probs(self, c: np.ndarray | float) -> np.ndarray:
        c_arr = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
        vals = chebyshev.chebval(2.0 * c_arr - 1.0, self._coef)  # (F+1, ...)
        return np.clip(np.moveaxis(np.asarray(vals), 0, -1), 0.0, 1.0)

    def stability(self, c: float) -> Stability:
        return self.model.stability(c)

    def error_moment(self, c: float) -> float:
        key = round(float(c), 12)
        if key not in self._moments:
            self._moments[key] = self.model.error_moment(key)
        return self._moments[key]
