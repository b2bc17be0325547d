"""Baseline event triggers: batched functions from observations to transmit decisions.

A trigger is any callable ``trigger(obs) -> decisions`` where ``obs`` is an
:class:`~ebenv.core.observation.Observation` for ``N`` networks of ``M`` loops and
``decisions`` is an ``(N, M)`` boolean array (True: this sample is an event). The built-in
triggers also accept a raw ``(N, M, d)`` array together with an
:class:`~ebenv.core.observation.ObservationSpec` via :meth:`Trigger.decide_array`.

================================  =========================================================
trigger                           decides an event when
================================  =========================================================
``Threshold(delta)``              ``|x_k - xhat_{F,k}|^2 > delta[m]``, ``m = min(d_{k-1}, F)``
``EventProbability(p)``           a coin with probability ``p[m]`` says so (the policy exactly
                                  as the paper's Markov chain models it)
``Periodic(period, phase)``       ``(k - phase) % period == 0``
``Always()`` / ``Never()``        always / never
``Random(p)``                     a coin with probability ``p`` says so (memoryless)
================================  =========================================================

Randomness. Randomised triggers (``EventProbability``, ``Random``) draw from
``Observation.rng``: inside the engine (``simulate``, the single-loop env's other loops) that
is the engine's seeded generator. With :meth:`Trigger.decide_array` pass it explicitly,
``trigger.decide_array(batch, env.spec, rng=env.np_random, step=env.period)``; a randomised
trigger called without ``rng`` raises :class:`ValueError` instead of drawing from an unseeded
generator. ``Periodic`` needs ``step`` (the period index) the same way.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from ebenv.core.observation import Observation, ObservationSpec
from ebenv.errors import InvalidInputError

__all__ = [
    "AnalysisModel",
    "Always",
    "EventProbability",
    "Never",
    "Periodic",
    "Random",
    "Threshold",
    "Trigger",
]

#: the triggers :meth:`Trigger.analysis_model` describes
_ANALYSABLE = "Threshold, EventProbability, Always or Never"


@dataclass(frozen=True)
class AnalysisModel:
    """What the analytical evaluator (:mod:`ebenv.analysis`) needs to know about a trigger.

    Attributes:
        kind: ``"threshold"`` (an event when ``|x - xhat_F|^2 > values[m]``),
            ``"probability"`` (an event with probability ``values[m]``, independent of the
            state), ``"always"`` or ``"never"`` (``values`` is ``(1.0,)`` / ``(0.0,)``).
        values: one value per memory index ``m = 0, 1, ..``; the last one repeats for larger
            indices.
    """

    kind: Literal["threshold", "probability", "always", "never"]
    values: tuple[float, ...]


def _per_memory(name: str, value: float | Sequence[float], low: float, high: float | None) -> tuple[float, ...]:
    values = [value] if np.ndim(value) == 0 else list(np.asarray(value, dtype=object).ravel())
    if not values:
        raise InvalidInputError(f"{name} must not be empty")
    out = []
    for i, v in enumerate(values):
        label = name if len(values) == 1 else f"{name}[{i}]"
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise InvalidInputError(f"{label} must be a number, got {v!r}") from None
        rng = f"[{low:g}, {high:g}]" if high is not None else f">= {low:g}"
        if not math.isfinite(f) or f < low or (high is not None and f > high):
            raise InvalidInputError(f"{label} must be {'in ' if high is not None else ''}{rng}, got {v!r}")
        out.append(f)
    return tuple(out)


def _lookup(values: tuple[float, ...], memory_index: np.ndarray) -> np.ndarray | float:
    """``values[min(m, len-1)]`` elementwise (a scalar when there is one value)."""
    if len(values) == 1:
        return values[0]
    table = np.asarray(values)
    return table[np.minimum(memory_index, len(values) - 1)]


class Trigger:
    """Base class of the built-in triggers.

    Attributes:
        needs_rng: the trigger draws from ``Observation.rng`` (``decide_array`` requires ``rng=``).
        needs_step: the trigger depends on the period index (``decide_array`` requires ``step=``).
    """

    needs_rng: bool = False
    needs_step: bool = False

    def __call__(self, obs: Observation) -> np.ndarray:
        raise NotImplementedError

    @property
    def offset_batchable(self) -> bool:
        """Whether an asynchronous engine may decide several sampling offsets in one call.

        True exactly for the deterministic loop-by-loop triggers (``Threshold``, ``Periodic``,
        ``Always``, ``Never``, not their subclasses): each loop's decision depends on its own
        observation and the period only, so batching gives the same trajectory bit for bit.
        """
        return type(self) in _OFFSET_BATCHABLE

    def decide_array(
        self,
        array: np.ndarray,
        spec: ObservationSpec,
        *,
        rng: np.random.Generator | None = None,
        step: int | None = None,
    ) -> np.ndarray:
        """Decide from a raw observation array ``(N, M, d)``, ``(M, d)`` or ``(d,)``.

        Args:
            array: observation vectors (see :mod:`ebenv.core.observation`).
            spec: their layout (``env.spec``).
            rng: the run's seeded generator (``env.np_random``); required by randomised triggers.
            step: the index ``k`` of the period being decided (``env.period``); required by
                :class:`Periodic`, 0 when omitted for the others.

        Raises:
            ValueError: ``rng`` or ``step`` is missing for a trigger that needs it.
        """
        if rng is None and self.needs_rng:
            raise InvalidInputError(
                f"{self!r} draws random numbers: pass the run's seeded generator, "
                "e.g. decide_array(batch, env.spec, rng=env.np_random)"
            )
        if step is None and self.needs_step:
            raise InvalidInputError(f"{self!r} depends on the period index: pass step=, e.g. step=env.period")
        arr = np.asarray(array)
        out = self(Observation.from_array(arr, spec, rng=rng, step=0 if step is None else int(step)))
        return out.reshape(arr.shape[:-1])

    def to_dict(self) -> dict[str, Any]:
        """Name and parameters, JSON-ready."""
        return {"trigger": type(self).__name__}

    def analysis_model(self) -> AnalysisModel:
        """The trigger as the analysis models it (:class:`AnalysisModel`).

        Raises:
            ValueError: the analysis cannot model this trigger: it takes a Threshold,
                EventProbability, Always or Never (not Periodic, Random or a learned policy).
        """
        raise InvalidInputError(f"the analysis models a {_ANALYSABLE} trigger, not {self!r}")

    def __repr__(self) -> str:
        params = {k: v for k, v in self.to_dict().items() if k != "trigger"}
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in params.items())})"


class Threshold(Trigger):
    """Event when the squared prediction error exceeds a threshold (the paper's ``Eq:InnoSched``).

    Args:
        delta: a threshold ``>= 0``, or one per memory index ``m = 0 .. F`` (the last value
            is used for larger indices when memory is unlimited).
    """

    def __init__(self, delta: float | Sequence[float]) -> None:
        values = _per_memory("Threshold.delta", delta, 0.0, None)
        self.delta: float | tuple[float, ...] = values[0] if np.ndim(delta) == 0 else values
        self._values = values

    def __call__(self, obs: Observation) -> np.ndarray:
        threshold = _lookup(self._values, obs.memory_index) if len(self._values) > 1 else self._values[0]
        return obs.pred_error_sq > threshold

    def to_dict(self) -> dict[str, Any]:
        return {"trigger": "Threshold", "delta": self.delta}

    def analysis_model(self) -> AnalysisModel:
        return AnalysisModel("threshold", self._values)


class EventProbability(Trigger):
    """Event with probability ``p[m]`` at memory index ``m = min(d_{k-1}, F)``.

    This is the event-triggering policy "as a set of probabilities" of the paper's Section V-B:
    ``p = (p_gamma_1, ..., p_gamma_F, p_gamma_f)``. Draws come from the run's generator.
    """

    needs_rng = True

    def __init__(self, p: float | Sequence[float]) -> None:
        values = _per_memory("EventProbability.p", p, 0.0, 1.0)
        self.p: tuple[float, ...] = values
        self._values = values

    def __call__(self, obs: Observation) -> np.ndarray:
        prob = _lookup(self._values, obs.memory_index)
        return obs.rng.random(obs.shape) < prob

    def to_dict(self) -> dict[str, Any]:
        return {"trigger": "EventProbability", "p": list(self.p)}

    def analysis_model(self) -> AnalysisModel:
        return AnalysisModel("probability", self._values)


class Random(Trigger):
    """Memoryless random trigger: an event with probability ``p`` at every sample."""

    needs_rng = True

    def __init__(self, p: float) -> None:
        self.p = _per_memory("Random.p", p, 0.0, 1.0)[0]

    def __call__(self, obs: Observation) -> np.ndarray:
        return obs.rng.random(obs.shape) < self.p

    def to_dict(self) -> dict[str, Any]:
        return {"trigger": "Random", "p": self.p}


class Periodic(Trigger):
    """Time-triggered: an event every ``period`` samples, at ``k = phase, phase + period, ...``.

    With ``stagger=True`` loop ``j`` uses phase ``(phase + j) % period``, so the loops take turns
    (a TDMA-like schedule) instead of all transmitting in the same periods.
    """

    needs_step = True

    def __init__(self, period: int, phase: int = 0, stagger: bool = False) -> None:
        if isinstance(period, bool) or not isinstance(period, int | np.integer) or period < 1:
            raise InvalidInputError(f"Periodic.period must be an integer >= 1, got {period!r}")
        if isinstance(phase, bool) or not isinstance(phase, int | np.integer) or not 0 <= phase < period:
            raise InvalidInputError(f"Periodic.phase must be an integer in [0, period = {period}), got {phase!r}")
        self.period = int(period)
        self.phase = int(phase)
        self.stagger = bool(stagger)

    def __call__(self, obs: Observation) -> np.ndarray:
        if not self.stagger:
            return np.full(obs.shape, (obs.step - self.phase) % self.period == 0)
        loops = np.arange(obs.shape[1])
        return np.broadcast_to((obs.step - self.phase - loops) % self.period == 0, obs.shape).copy()

    def to_dict(self) -> dict[str, Any]:
        return {"trigger": "Periodic", "period": self.period, "phase": self.phase, "stagger": self.stagger}


class Always(Trigger):
    """Every sample is an event (time-triggered at every period)."""

    def __call__(self, obs: Observation) -> np.ndarray:
        return np.ones(obs.shape, dtype=bool)

    def analysis_model(self) -> AnalysisModel:
        return AnalysisModel("always", (1.0,))


class Never(Trigger):
    """No sample is ever an event (open loop on the model)."""

    def __call__(self, obs: Observation) -> np.ndarray:
        return np.zeros(obs.shape, dtype=bool)

    def analysis_model(self) -> AnalysisModel:
        return AnalysisModel("never", (0.0,))


#: Triggers whose decisions an asynchronous engine may batch over sampling offsets.
_OFFSET_BATCHABLE = (Threshold, Periodic, Always, Never)
