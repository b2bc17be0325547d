"""Configuration of a network of event-triggered control loops.

Three frozen dataclasses describe a network completely:

* :class:`LoopConfig` -- one linear plant ``x+ = A x + B u + w`` with its LQG weights;
* :class:`ChannelConfig` -- the shared channel: ``R`` contention slots per sampling period,
  p-persistent CSMA with persistence ``p_alpha`` (one value per slot), synchronous or
  asynchronous (a frame of ``T`` slots with per-loop sampling offsets), packet loss;
* :class:`NetworkConfig` -- the loops, the channel, the trigger memory ``F`` and the episode
  horizon.

Every value is validated once, at construction; an invalid value raises :class:`ValueError`
whose message names the field and the allowed range. Configurations are immutable: use
:meth:`NetworkConfig.replace` to derive a new, validated one. The paper's networks ship as
named presets (:func:`presets`, :func:`preset`), and configurations load from and save to
TOML (:func:`load_toml`, :func:`save_toml`, :meth:`NetworkConfig.to_dict`).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "ChannelConfig",
    "LoopConfig",
    "NetworkConfig",
    "load_toml",
    "preset",
    "presets",
    "save_toml",
]

ArrayLike = float | int | Sequence[float] | Sequence[Sequence[float]] | np.ndarray


# --------------------------------------------------------------------------- validators


def _matrix(name: str, value: ArrayLike) -> np.ndarray:
    """Turn a scalar, vector or matrix into a finite, read-only 2-D float64 array."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real number or matrix, got {value!r}") from exc
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    elif arr.ndim == 1:
        arr = arr.reshape(-1, 1)
    elif arr.ndim != 2:
        raise ValueError(f"{name} must be a scalar or a 2-D matrix, got an array of shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name} must not be empty")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf), got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


def _psd(name: str, arr: np.ndarray, size: int) -> None:
    """Check that ``arr`` is a symmetric positive semidefinite ``size x size`` matrix."""
    if arr.shape != (size, size):
        raise ValueError(f"{name} must have shape ({size}, {size}), got {arr.shape}")
    scale = max(1.0, float(np.max(np.abs(arr))))
    if not np.allclose(arr, arr.T, rtol=0.0, atol=1e-9 * scale):
        raise ValueError(f"{name} must be symmetric, got {arr.tolist()}")
    min_eig = float(np.min(np.linalg.eigvalsh(arr)))
    if min_eig < -1e-9 * scale:
        raise ValueError(
            f"{name} must be positive semidefinite (eigenvalues >= 0), its smallest eigenvalue is {min_eig:.3g}"
        )


def _probability(name: str, value: Any) -> float:
    try:
        p = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}") from exc
    if not math.isfinite(p) or not 0.0 <= p <= 1.0:
        raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")
    return p


def _integer(name: str, value: Any, minimum: int, extra: str = "") -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise ValueError(f"{name} must be an integer >= {minimum}{extra}, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}{extra}, got {value!r}")
    return int(value)


def _array_eq(a: Any, b: Any) -> bool:
    return all(
        np.array_equal(getattr(a, f.name), getattr(b, f.name))
        if isinstance(getattr(a, f.name), np.ndarray)
        else getattr(a, f.name) == getattr(b, f.name)
        for f in fields(a)
    )


# --------------------------------------------------------------------------- loops


@dataclass(frozen=True, eq=False)
class LoopConfig:
    """One control loop: plant ``x+ = A x + B u + w`` and its LQG stage cost.

    Args:
        A: state matrix, ``n x n`` (a scalar for ``n = 1``).
        B: input matrix, ``n x m`` (a scalar for ``n = m = 1``).
        W: covariance of the process noise ``w``, ``n x n``, symmetric PSD.
        X0: covariance of the initial state ``x_0``, ``n x n``, symmetric PSD.
        Q1: state weight of the stage cost ``x'Q1x + u'Q2u``, ``n x n``, symmetric PSD.
        Q2: input weight, ``m x m``, symmetric PSD (zero is allowed when ``B'PB`` is
            invertible, as in the paper's scalar plants).
    """

    A: np.ndarray
    B: np.ndarray
    W: np.ndarray = field(default_factory=lambda: np.ones((1, 1)))
    X0: np.ndarray = field(default_factory=lambda: np.ones((1, 1)))
    Q1: np.ndarray = field(default_factory=lambda: np.ones((1, 1)))
    Q2: np.ndarray = field(default_factory=lambda: np.zeros((1, 1)))

    def __post_init__(self) -> None:
        A = _matrix("LoopConfig.A", self.A)
        if A.shape[0] != A.shape[1]:
            raise ValueError(f"LoopConfig.A must be a square matrix (n x n), got shape {A.shape}")
        n = A.shape[0]
        B = _matrix("LoopConfig.B", self.B)
        if B.shape[0] != n:
            raise ValueError(f"LoopConfig.B must have n = {n} rows to match A, got shape {B.shape}")
        m = B.shape[1]
        values = {"A": A, "B": B}
        for name, size in (("W", n), ("X0", n), ("Q1", n), ("Q2", m)):
            arr = _matrix(f"LoopConfig.{name}", getattr(self, name))
            if arr.size == 1 and size > 1 and name in ("W", "X0", "Q1", "Q2"):
                arr = _matrix(f"LoopConfig.{name}", float(arr[0, 0]) * np.eye(size))
            _psd(f"LoopConfig.{name}", arr, size)
            values[name] = arr
        for name, arr in values.items():
            object.__setattr__(self, name, arr)

    @property
    def n(self) -> int:
        """State dimension."""
        return int(self.A.shape[0])

    @property
    def m(self) -> int:
        """Input dimension."""
        return int(self.B.shape[1])

    def to_dict(self) -> dict[str, list[list[float]]]:
        return {f.name: getattr(self, f.name).tolist() for f in fields(self)}

    def __eq__(self, other: object) -> bool:
        return isinstance(other, LoopConfig) and _array_eq(self, other)

    def __hash__(self) -> int:
        return hash(tuple(getattr(self, f.name).tobytes() for f in fields(self)))

    def __repr__(self) -> str:
        parts = ", ".join(f"{f.name}={getattr(self, f.name).tolist()}" for f in fields(self))
        return f"LoopConfig({parts})"


# --------------------------------------------------------------------------- channel


@dataclass(frozen=True)
class ChannelConfig:
    """The shared channel: p-persistent CSMA with ``R`` contention slots per period.

    Args:
        R: contention (retransmission) slots per sampling period, ``R >= 1``. A loop with an
            event transmits in each of its ``R`` slots with probability ``p_alpha[r]`` until
            it is alone in a slot (delivery, acknowledged) or its slots run out.
        p_alpha: persistence per slot, in ``[0, 1]``: a scalar (the same in every slot) or
            one value per slot. Stored as a tuple of ``R`` floats.
        T: ``None`` for a synchronous network (all loops sample at the same slot). An integer
            ``T >= R`` makes the network asynchronous: a global timeline of slots, loop ``j``
            samples at slots ``o_j + k T`` and its ``R`` attempts take the ``R`` slots that
            start there, so stages of different loops share slots.
        offsets: asynchronous mode only: the sampling offsets ``o_j`` in ``[0, T)``, one per
            loop, or ``None`` to draw them uniformly at every reset.
        p_loss: probability, in ``[0, 1]``, that a packet alone in its slot is still lost
            (independently); the sender sees no ACK and keeps contending.
    """

    R: int
    p_alpha: float | tuple[float, ...]
    T: int | None = None
    offsets: tuple[int, ...] | None = None
    p_loss: float = 0.0

    def __post_init__(self) -> None:
        R = _integer("ChannelConfig.R", self.R, 1, " and <= 255")
        if R > 255:
            raise ValueError(f"ChannelConfig.R must be an integer >= 1 and <= 255, got {R}")
        if np.ndim(self.p_alpha) == 0:
            p_alpha = (_probability("ChannelConfig.p_alpha", self.p_alpha),) * R
        else:
            values = list(np.asarray(self.p_alpha, dtype=object).ravel())
            if len(values) != R:
                raise ValueError(
                    f"ChannelConfig.p_alpha must be a scalar or have one value per slot "
                    f"(R = {R}), got {len(values)} values"
                )
            p_alpha = tuple(_probability(f"ChannelConfig.p_alpha[{i}]", v) for i, v in enumerate(values))
        T = self.T
        if T is not None:
            T = _integer("ChannelConfig.T", T, R, f" (T >= R = {R}) or None for synchronous mode")
        offsets = self.offsets
        if offsets is not None:
            if T is None:
                raise ValueError(
                    "ChannelConfig.offsets needs asynchronous mode: set ChannelConfig.T (>= R) or leave offsets as None"
                )
            offsets = tuple(
                _integer(f"ChannelConfig.offsets[{i}]", o, 0, f" and < T = {T}")
                for i, o in enumerate(np.asarray(offsets, dtype=object).ravel())
            )
            for i, o in enumerate(offsets):
                if o >= T:
                    raise ValueError(f"ChannelConfig.offsets[{i}] must be in [0, T = {T}), got {o}")
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "p_alpha", p_alpha)
        object.__setattr__(self, "T", T)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "p_loss", _probability("ChannelConfig.p_loss", self.p_loss))

    @property
    def synchronous(self) -> bool:
        """True when all loops sample in the same slot (``T is None``)."""
        return self.T is None

    @property
    def frame(self) -> int:
        """Slots per sampling period: ``T`` in asynchronous mode, ``R`` in synchronous mode."""
        return self.R if self.T is None else self.T

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"R": self.R, "p_alpha": list(self.p_alpha), "p_loss": self.p_loss}
        if self.T is not None:
            out["T"] = self.T
        if self.offsets is not None:
            out["offsets"] = list(self.offsets)
        return out


# --------------------------------------------------------------------------- network


@dataclass(frozen=True)
class NetworkConfig:
    """A network: M loops sharing one channel.

    Args:
        loops: one :class:`LoopConfig` per loop (``M >= 1``); loops may differ.
        channel: the shared :class:`ChannelConfig`.
        memory: the trigger memory ``F`` (an integer >= 1), or ``None`` for unlimited memory.
            The scheduler input is ``x_k - xhat_{F,k}``: the prediction error from the last
            delivered state while the delay is below ``F``, and from ``x_{k-F}`` otherwise
            (the paper's ``Eq:PredEst``).
        horizon: episode length in sampling periods, ``>= 1`` (environments truncate there).
    """

    loops: tuple[LoopConfig, ...]
    channel: ChannelConfig
    memory: int | None = None
    horizon: int = 1000

    def __post_init__(self) -> None:
        loops = tuple(self.loops) if isinstance(self.loops, Sequence) else None
        if not loops:
            raise ValueError("NetworkConfig.loops must hold at least one LoopConfig (M >= 1)")
        if len(loops) > 100_000:
            raise ValueError(f"NetworkConfig.loops must hold at most 100000 loops, got {len(loops)}")
        for i, loop in enumerate(loops):
            if not isinstance(loop, LoopConfig):
                raise ValueError(f"NetworkConfig.loops[{i}] must be a LoopConfig, got {type(loop).__name__}")
        if not isinstance(self.channel, ChannelConfig):
            raise ValueError(f"NetworkConfig.channel must be a ChannelConfig, got {type(self.channel).__name__}")
        if self.channel.offsets is not None and len(self.channel.offsets) != len(loops):
            raise ValueError(
                f"ChannelConfig.offsets must have one offset per loop (M = {len(loops)}), "
                f"got {len(self.channel.offsets)}"
            )
        if self.memory is not None:
            object.__setattr__(
                self, "memory", _integer("NetworkConfig.memory", self.memory, 1, " or None for unlimited memory")
            )
        object.__setattr__(self, "horizon", _integer("NetworkConfig.horizon", self.horizon, 1))
        object.__setattr__(self, "loops", loops)

    @property
    def M(self) -> int:
        """Number of loops."""
        return len(self.loops)

    @property
    def n_max(self) -> int:
        """Largest state dimension over the loops (observations are padded to it)."""
        return max(loop.n for loop in self.loops)

    @property
    def m_max(self) -> int:
        """Largest input dimension over the loops."""
        return max(loop.m for loop in self.loops)

    def replace(self, **changes: Any) -> NetworkConfig:
        """Return a copy with some fields changed, validated again.

        Besides the dataclass fields (``loops``, ``channel``, ``memory``, ``horizon``) this
        accepts channel fields directly (``R``, ``p_alpha``, ``T``, ``offsets``, ``p_loss``)
        and ``M`` to resize a homogeneous network (every loop copies loop 0).
        """
        channel_keys = {f.name for f in fields(ChannelConfig)}
        channel_changes = {k: changes.pop(k) for k in list(changes) if k in channel_keys}
        if "M" in changes:
            M = _integer("NetworkConfig.M", changes.pop("M"), 1)
            changes.setdefault("loops", (self.loops[0],) * M)
        unknown = set(changes) - {f.name for f in fields(NetworkConfig)}
        if unknown:
            raise ValueError(f"NetworkConfig.replace got unknown field(s) {sorted(unknown)}")
        if channel_changes:
            base = changes.get("channel", self.channel)
            merged = {f.name: getattr(base, f.name) for f in fields(ChannelConfig)} | channel_changes
            if "R" in channel_changes and "p_alpha" not in channel_changes and len(set(base.p_alpha)) == 1:
                merged["p_alpha"] = base.p_alpha[0]
            changes["channel"] = ChannelConfig(**merged)
        current = {f.name: getattr(self, f.name) for f in fields(self)}
        return NetworkConfig(**(current | changes))

    def to_dict(self) -> dict[str, Any]:
        """A plain, TOML-ready dictionary (see :func:`from_dict`)."""
        out: dict[str, Any] = {"horizon": self.horizon, "channel": self.channel.to_dict()}
        if self.memory is not None:
            out["memory"] = self.memory
        out["loops"] = [loop.to_dict() for loop in self.loops]
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> NetworkConfig:
        """Build a configuration from a dictionary as written by :meth:`to_dict`.

        ``preset = "NAME"`` starts from a preset and the other keys override it (a
        ``[channel]`` table overrides the preset's channel field by field). A loop entry may
        carry ``count = K`` to stand for K identical loops. ``memory = "none"`` (or a missing
        key with no preset) means unlimited memory.
        """
        if not isinstance(data, dict):
            raise ValueError(f"a network configuration must be a table, got {type(data).__name__}")
        data = dict(data)
        known = {"preset", "loops", "channel", "memory", "horizon"}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown configuration key(s) {sorted(unknown)}; allowed: {sorted(known)}")
        changes: dict[str, Any] = {}
        if "loops" in data:
            loops: list[LoopConfig] = []
            if not isinstance(data["loops"], list):
                raise ValueError("loops must be an array of tables ([[loops]] in TOML)")
            for i, entry in enumerate(data["loops"]):
                if not isinstance(entry, dict):
                    raise ValueError(f"loops[{i}] must be a table")
                entry = dict(entry)
                count = _integer(f"loops[{i}].count", entry.pop("count", 1), 1)
                allowed = {f.name for f in fields(LoopConfig)}
                bad = set(entry) - allowed
                if bad:
                    raise ValueError(f"loops[{i}] has unknown key(s) {sorted(bad)}; allowed: {sorted(allowed)}")
                if "A" not in entry or "B" not in entry:
                    raise ValueError(f"loops[{i}] must give A and B")
                loops.extend([LoopConfig(**entry)] * count)
            changes["loops"] = tuple(loops)
        if "channel" in data:
            if not isinstance(data["channel"], dict):
                raise ValueError("channel must be a table ([channel] in TOML)")
            allowed = {f.name for f in fields(ChannelConfig)}
            bad = set(data["channel"]) - allowed
            if bad:
                raise ValueError(f"channel has unknown key(s) {sorted(bad)}; allowed: {sorted(allowed)}")
            base = preset(data["preset"]).channel.to_dict() if "preset" in data else {}
            merged = base | data["channel"]
            if "R" in data["channel"] and "p_alpha" not in data["channel"] and len(set(base.get("p_alpha", []))) == 1:
                merged["p_alpha"] = base["p_alpha"][0]  # the preset's common persistence, for the new R
            missing = {"R", "p_alpha"} - set(merged)
            if missing:
                raise ValueError(f"channel must give {' and '.join(sorted(missing))}")
            changes["channel"] = ChannelConfig(**merged)
        if "memory" in data:
            memory = data["memory"]
            changes["memory"] = None if isinstance(memory, str) and memory.lower() == "none" else memory
        if "horizon" in data:
            changes["horizon"] = data["horizon"]
        if "preset" in data:
            return preset(data["preset"]).replace(**changes)
        if "loops" not in changes or "channel" not in changes:
            raise ValueError("a configuration without a preset must give [channel] and [[loops]]")
        changes.setdefault("memory", None)
        return cls(**changes)


# --------------------------------------------------------------------------- TOML


def load_toml(path: str | Path) -> NetworkConfig:
    """Load a :class:`NetworkConfig` from a TOML file (format of :meth:`NetworkConfig.to_dict`)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ValueError(f"cannot read configuration file {str(path)!r}: {exc.strerror}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"configuration file {str(path)!r} is not valid TOML: {exc}") from exc
    return NetworkConfig.from_dict(data)


def save_toml(config: NetworkConfig, path: str | Path) -> Path:
    """Write ``config`` as TOML, atomically (a temporary file renamed into place)."""
    import tomli_w

    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(tomli_w.dumps(config.to_dict()))
    tmp.replace(path)
    return path


# --------------------------------------------------------------------------- presets

#: Memory F that reproduces the simulation column of the paper's Table 1 (see
#: ``tests/test_paper_table1.py`` and ``docs/model.md``): with Delta = 1 the paper's event
#: probabilities 0.3171 (right after a delivery) and 0.5138 (all longer delays lumped) and
#: its simulated reliability and five busy probabilities come out of the simulator with
#: F = 3; F = 2 and F = 4 miss the busy probabilities by more than 0.01.
PAPER_MEMORY = 3


def _scalar_loops(M: int) -> tuple[LoopConfig, ...]:
    # A = B = 1, w ~ N(0, 1) as in the paper's Example 1. The paper gives no Q1, Q2: we use
    # Q1 = 1, Q2 = 0 (so the LQR gain is the deadbeat L = 1) and x_0 ~ N(0, 1).
    return (LoopConfig(A=1.0, B=1.0, W=1.0, X0=1.0, Q1=1.0, Q2=0.0),) * M


def _paper_network() -> NetworkConfig:
    """M = 10, R = 5, p_alpha = 0.2, A = B = 1, w ~ N(0, 1): the paper's Example 1
    (``Ex:Setup``), the network of Table 1 (``Ex:Setup2``) and of Example 3 (``Ex:Retx``)."""
    return NetworkConfig(_scalar_loops(10), ChannelConfig(R=5, p_alpha=0.2), memory=PAPER_MEMORY, horizon=1000)


def _two_loops_no_retx() -> NetworkConfig:
    """M = 2, R = 1, p_alpha = 0.5: the paper's Example 2 (``Ex:NoRetx``)."""
    return NetworkConfig(_scalar_loops(2), ChannelConfig(R=1, p_alpha=0.5), memory=PAPER_MEMORY, horizon=1000)


def _two_loops_unsaturated() -> NetworkConfig:
    """M = 2, R = 5, p_alpha = 0.2, synchronous, the sampling period holds the five slots:
    the paper's Example 4 (``Ex:Unsat``)."""
    return NetworkConfig(_scalar_loops(2), ChannelConfig(R=5, p_alpha=0.2), memory=PAPER_MEMORY, horizon=1000)


def _async_five_loops() -> NetworkConfig:
    """M = 5, frame T = 3 slots, R = 2, p_alpha = 0.4, offsets drawn uniformly at every
    reset: the paper's Example 5 (``Ex:Async``)."""
    return NetworkConfig(_scalar_loops(5), ChannelConfig(R=2, p_alpha=0.4, T=3), memory=PAPER_MEMORY, horizon=1000)


_PRESETS: dict[str, Callable[[], NetworkConfig]] = {
    "paper_network": _paper_network,
    "two_loops_no_retx": _two_loops_no_retx,
    "two_loops_unsaturated": _two_loops_unsaturated,
    "async_five_loops": _async_five_loops,
}


def presets() -> list[str]:
    """Names of the built-in networks."""
    return list(_PRESETS)


def preset(name: str) -> NetworkConfig:
    """The built-in network ``name`` (one of :func:`presets`)."""
    try:
        return _PRESETS[name]()
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(_PRESETS)}") from None


def preset_description(name: str) -> str:
    """One-line description of a preset (where it comes from in the paper)."""
    preset(name)
    return " ".join((_PRESETS[name].__doc__ or "").split())
