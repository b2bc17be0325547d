"""What a sensor node knows when it decides: the observation layout and its named views.

Every loop (agent) observes a float32 vector of ``2 n + 3`` entries, ``n`` the largest state
dimension in the network (smaller loops are zero-padded):

======================  =========================================================================
entries                 meaning
======================  =========================================================================
``[0, n)``              prediction error the scheduler sees, ``x_k - xhat_{F,k}`` (memory ``F``)
``[n, 2n)``             estimation error the sensor knows through ACKs, ``x_k - xhat_{k|k-1}``
``2n``                  delay since the last delivery, ``min(d_{k-1}, cap) / cap``
``2n + 1``              the agent's last outcome: 1 delivered, -1 event not delivered, 0 no event
``2n + 2``              carrier sensing over the last period: fraction of its ``R`` slots in which
                        another loop transmitted
======================  =========================================================================

``cap`` is :attr:`ObservationSpec.delay_cap` (``max(16, F)``), so the memory index
``m = min(d_{k-1}, F)`` is recovered exactly from the delay entry. Triggers receive an
:class:`Observation`: the ``(N, M, d)`` array plus named ``(N, M)`` views of each field.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ebenv.errors import InvalidInputError

if TYPE_CHECKING:
    from ebenv.config import NetworkConfig

__all__ = ["Observation", "ObservationSpec"]


@dataclass(frozen=True)
class ObservationSpec:
    """Layout of one agent's observation vector for a given network."""

    n: int
    memory: int | None
    R: int

    @classmethod
    def from_config(cls, config: NetworkConfig) -> ObservationSpec:
        """The layout of ``config``'s observations, without building an engine: ``n`` the
        largest state dimension, ``memory`` the network's ``F``, ``R`` its attempts per period."""
        return cls(n=config.n_max, memory=config.memory, R=config.channel.R)

    @property
    def delay_cap(self) -> int:
        """Delays at or above this value are reported as this value."""
        return max(16, self.memory or 0)

    @property
    def size(self) -> int:
        """Length ``d`` of one observation vector."""
        return 2 * self.n + 3

    @property
    def pred_error(self) -> slice:
        return slice(0, self.n)

    @property
    def est_error(self) -> slice:
        return slice(self.n, 2 * self.n)

    @property
    def delay(self) -> int:
        return 2 * self.n

    @property
    def outcome(self) -> int:
        return 2 * self.n + 1

    @property
    def busy(self) -> int:
        return 2 * self.n + 2

    def names(self) -> list[str]:
        """Human-readable name of each entry."""
        return (
            [f"pred_error[{i}]" for i in range(self.n)]
            + [f"est_error[{i}]" for i in range(self.n)]
            + ["delay", "last_outcome", "busy_fraction"]
        )

    def to_dict(self) -> dict[str, int | None]:
        return {"n": self.n, "memory": self.memory, "R": self.R, "size": self.size}


class Observation:
    """A batch of observations ``(N, M, d)`` with named views, handed to triggers.

    Build one from an array with :meth:`from_array`; the engine builds them from its state
    without materialising :attr:`array` unless a trigger asks for it.

    Attributes:
        spec: the layout.
        rng: the run's random generator (randomised triggers draw from it). An observation
            built without one raises :class:`ValueError` when a trigger asks for it: drawing
            from an unseeded generator would make seeded runs irreproducible.
        step: index ``k`` of the sampling period being decided.
    """

    def __init__(
        self,
        spec: ObservationSpec,
        *,
        rng: np.random.Generator | None = None,
        step: int = 0,
        array: np.ndarray | None = None,
        fields: dict[str, np.ndarray | Callable[[], np.ndarray]] | None = None,
    ) -> None:
        if array is None and fields is None:
            raise InvalidInputError("Observation needs an array or fields")
        self.spec = spec
        self._rng = rng
        self.step = step
        self._array = array
        self._fields = fields or {}
        # (plain properties cache these two: functools.cached_property takes a lock on every
        # first access before Python 3.12, which costs as much as the computation itself here)
        self._memory_index: np.ndarray | None = None
        self._pred_error_sq: np.ndarray | None = None

    @classmethod
    def from_array(
        cls,
        array: np.ndarray,
        spec: ObservationSpec,
        *,
        rng: np.random.Generator | None = None,
        step: int = 0,
    ) -> Observation:
        """Wrap an observation array of shape ``(N, M, d)``, ``(M, d)`` or ``(d,)``."""
        arr = np.asarray(array, dtype=np.float32)
        if arr.shape[-1:] != (spec.size,):
            raise InvalidInputError(f"observation must end in a dimension of size {spec.size}, got shape {arr.shape}")
        while arr.ndim < 3:
            arr = arr[None]
        return cls(spec, rng=rng, step=step, array=arr)

    @property
    def rng(self) -> np.random.Generator:
        """The run's generator; raises :class:`ValueError` when the observation was built without one."""
        if self._rng is None:
            raise InvalidInputError(
                "this observation has no random generator: pass rng= (e.g. "
                "trigger.decide_array(batch, env.obs_spec, rng=env.np_random)) so that seeded runs are reproducible"
            )
        return self._rng

    @property
    def shape(self) -> tuple[int, int]:
        """``(N, M)``: networks and loops."""
        return self.delay.shape

    @property
    def array(self) -> np.ndarray:
        """The ``(N, M, d)`` float32 observation array."""
        if self._array is None:
            f = self._field
            s = self.spec
            delay = np.minimum(f("delay"), s.delay_cap) * (1.0 / s.delay_cap)
            parts = (f("pred_error"), f("est_error"), delay[..., None], f("outcome")[..., None], f("busy")[..., None])
            out = np.concatenate(parts, axis=-1, dtype=np.float32, casting="unsafe")
            self._array = out
        return self._array

    def _field(self, name: str) -> np.ndarray:
        if name in self._fields:
            value = self._fields[name]
            if callable(value):  # computed on first use
                value = self._fields[name] = value()
            return value
        arr, s = self._array, self.spec
        assert arr is not None
        if name == "pred_error":
            value = arr[..., s.pred_error]
        elif name == "est_error":
            value = arr[..., s.est_error]
        elif name == "delay":
            value = np.rint(arr[..., s.delay] * s.delay_cap).astype(np.int64)
        elif name == "outcome":
            value = arr[..., s.outcome]
        else:
            value = arr[..., s.busy]
        self._fields[name] = value
        return value

    @property
    def pred_error(self) -> np.ndarray:
        """``(N, M, n)`` prediction error ``x_k - xhat_{F,k}`` (the scheduler input)."""
        return self._field("pred_error")

    @property
    def est_error(self) -> np.ndarray:
        """``(N, M, n)`` prior estimation error ``x_k - xhat_{k|k-1}``."""
        return self._field("est_error")

    @property
    def delay(self) -> np.ndarray:
        """``(N, M)`` integer delay ``d_{k-1}`` (capped at ``spec.delay_cap`` when built from an array)."""
        return self._field("delay")

    @property
    def outcome(self) -> np.ndarray:
        """``(N, M)`` last outcome: 1 delivered, -1 event not delivered, 0 no event."""
        return self._field("outcome")

    @property
    def busy(self) -> np.ndarray:
        """``(N, M)`` fraction of the last period's slots sensed busy."""
        return self._field("busy")

    @property
    def memory_index(self) -> np.ndarray:
        """``(N, M)`` memory index ``m = min(d_{k-1}, F)`` (computed once)."""
        m = self._memory_index
        if m is None:
            F = self.spec.memory
            m = self._memory_index = self.delay if F is None else np.minimum(self.delay, F)
        return m

    @property
    def pred_error_sq(self) -> np.ndarray:
        """``(N, M)`` squared norm of the prediction error ``|x_k - xhat_{F,k}|^2`` (computed once)."""
        sq = self._pred_error_sq
        if sq is None:
            e = self.pred_error
            if e.shape[-1] == 1:
                e0 = e[..., 0]
                sq = e0 * e0
            else:
                sq = np.einsum("...i,...i->...", e, e)
            self._pred_error_sq = sq
        return sq
