"""Input checks and info layouts shared by the PettingZoo, Gymnasium and SB3 environments.

One rule for actions everywhere: an action is ``0`` or ``1`` given as an integer or a bool
(Python ``int``/``bool``, numpy integer/bool scalars or 0-d arrays). Floats (also ``1.0``),
``nan``, strings and other objects are rejected with a :class:`ValueError` that names the
agent or environment index and the value. In ``action_mode="persistence"`` and
``"priority"`` the same rule admits the integers ``0 .. K`` (``K`` persistence levels or
priority classes; :func:`level_action`, :func:`level_actions`); the continuous priority
action is a finite number inside its bounds (:func:`priority_action`, :func:`priority_actions`).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np

from ebenv.config import NetworkConfig
from ebenv.core.engine import validate_offsets
from ebenv.errors import InvalidInputError

__all__ = [
    "BACKOFF_KEY",
    "DIVERGENCE_KEYS",
    "INFO_KEYS",
    "PERSISTENCE_KEY",
    "PRIORITY_KEY",
    "RESET_OPTIONS",
    "STEP_KEYS",
    "backoff_text",
    "binary_action",
    "binary_actions",
    "level_action",
    "level_actions",
    "neutral_info",
    "priority_action",
    "priority_actions",
    "priority_text",
    "reset_offsets",
]

#: The per-agent info fields of one period, from the engine's step result. Every step and every
#: reset carries them, and :data:`DIVERGENCE_KEYS` as well (:data:`STEP_KEYS`).
INFO_KEYS = ("closed", "event", "delivered", "attempts", "delivery_slot", "collisions", "cost")

#: In every agent's info of every step and reset: ``diverged`` (this step ended the episode by a
#: divergence of some loop of the network) and ``loop_diverged`` (this agent's own loop diverged);
#: both False except in the step that terminates an episode by divergence (and False at reset).
DIVERGENCE_KEYS = ("diverged", "loop_diverged")

#: Every key of every info in every face and mode, at reset and at each step: :data:`INFO_KEYS`
#: and :data:`DIVERGENCE_KEYS` (the modes add :data:`PERSISTENCE_KEY` or :data:`PRIORITY_KEY`).
#: Wrappers that build their info spec from ``reset`` (TorchRL, BenchMARL) see them all.
STEP_KEYS = INFO_KEYS + DIVERGENCE_KEYS

#: Added to every agent's info in ``action_mode="persistence"`` (steps and reset): the per-slot
#: transmit probability the agent's action chose (0.0 silent; 0.0 at reset).
PERSISTENCE_KEY = "persistence"

#: Added to every agent's info in ``action_mode="priority"`` (steps and reset): the priority the
#: agent's action sent to the channel, its class's level plus the jitter (``-inf`` silent;
#: ``-inf`` at reset).
PRIORITY_KEY = "priority"

#: Added to every agent's info in ``action_mode="backoff"`` (steps and reset): the backoff the
#: agent's action sent to the channel, in mini-slots (``-1.0`` silent; ``-1.0`` at reset).
BACKOFF_KEY = "backoff"

#: The reset options the environments understand.
RESET_OPTIONS = ("offsets",)


def neutral_info(persistence: bool = False, *, priority: bool = False, backoff: bool = False) -> dict[str, Any]:
    """The info of an agent at reset: every step key (:data:`STEP_KEYS`), with "nothing happened
    yet" values (``diverged`` and ``loop_diverged`` False).

    ``persistence``: add :data:`PERSISTENCE_KEY` (0.0), as ``action_mode="persistence"`` does;
    ``priority``: add :data:`PRIORITY_KEY` (``-inf``), as ``action_mode="priority"`` does;
    ``backoff``: add :data:`BACKOFF_KEY` (``-1.0``), as ``action_mode="backoff"`` does.
    """
    info: dict[str, Any] = {
        "closed": False,
        "event": False,
        "delivered": False,
        "attempts": 0,
        "delivery_slot": 0,
        "collisions": 0,
        "cost": 0.0,
        "diverged": False,
        "loop_diverged": False,
    }
    if persistence:
        info[PERSISTENCE_KEY] = 0.0
    if priority:
        info[PRIORITY_KEY] = float("-inf")
    if backoff:
        info[BACKOFF_KEY] = -1.0
    return info


def _describe(value: Any) -> str:
    return f"{value!r} ({type(value).__name__})"


def binary_action(value: Any, name: str) -> bool:
    """One action as a bool; ``name`` (e.g. ``"action of loop_3"``) is used in the error.

    Raises:
        ValueError: ``value`` is not an integer or bool equal to 0 or 1.
    """
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        if value in (0, 1):
            return bool(value)
        raise InvalidInputError(f"{name} must be 0 or 1, got {_describe(value)}")
    if isinstance(value, np.ndarray) and value.size == 1 and value.dtype.kind in "biu":
        return binary_action(value.reshape(-1)[0], name)
    raise InvalidInputError(f"{name} must be 0 or 1 (an integer or bool), got {_describe(value)}")


def binary_actions(actions: Any, shape: tuple[int, ...], name: str = "actions") -> np.ndarray:
    """A batch of actions of exactly ``shape`` as a boolean array (a new array).

    Raises:
        ValueError: wrong shape, a non-integer dtype, or a value other than 0 and 1, naming
            the first offending index.
    """
    arr = np.asarray(actions)
    if arr.dtype.kind not in "biu":
        raise InvalidInputError(
            f"{name} must be integers 0 or 1 (or bools), got dtype {arr.dtype} in {_describe(actions)}"
        )
    if arr.shape != shape:
        raise InvalidInputError(f"{name} must have shape {shape}, got shape {arr.shape}")
    if arr.dtype.kind != "b" and (arr.view(f"u{arr.dtype.itemsize}") > 1).any():  # negatives wrap to large
        bad = (arr != 0) & (arr != 1)
        if bad.any():
            i = tuple(int(v) for v in np.argwhere(bad)[0])
            where = i[0] if len(i) == 1 else i
            raise InvalidInputError(f"{name} must be 0 or 1, got {arr[i]!r} at index {where}")
    return arr.astype(bool)


def level_action(value: Any, K: int, name: str, what: str = "persistence level") -> int:
    """One persistence-mode action as an int in ``[0, K]`` (0: silent, ``a``: level ``a``).

    Integers and bools (numpy scalars and 0-d or one-element integer arrays too) are accepted;
    ``name`` (e.g. ``"action of loop_3"``) is used in the error, ``what`` for what ``a`` names
    (``"priority level"`` in ``action_mode="priority"``).

    Raises:
        ValueError: ``value`` is not an integer in ``[0, K]``.
    """
    if isinstance(value, bool | np.bool_):
        return int(value)
    if isinstance(value, int | np.integer):
        if 0 <= value <= K:
            return int(value)
        raise InvalidInputError(
            f"{name} must be an integer in [0, {K}] (0 silent, a: {what} a), got {_describe(value)}"
        )
    if isinstance(value, np.ndarray) and value.size == 1 and value.dtype.kind in "biu":
        return level_action(value.reshape(-1)[0], K, name, what)
    raise InvalidInputError(f"{name} must be an integer in [0, {K}] (0 silent, a: {what} a), got {_describe(value)}")


def level_actions(actions: Any, shape: tuple[int, ...], K: int, name: str = "actions") -> np.ndarray:
    """A batch of persistence-mode actions of exactly ``shape`` as an int64 array in ``[0, K]`` (a new array).

    Raises:
        ValueError: wrong shape, a non-integer dtype, or a value outside ``[0, K]``, naming the
            first offending index.
    """
    arr = np.asarray(actions)
    if arr.dtype.kind not in "biu":
        raise InvalidInputError(
            f"{name} must be integers in [0, {K}] (or bools), got dtype {arr.dtype} in {_describe(actions)}"
        )
    if arr.shape != shape:
        raise InvalidInputError(f"{name} must have shape {shape}, got shape {arr.shape}")
    out = arr.astype(np.int64)
    bad = arr > K if arr.dtype.kind == "u" else (out < 0) | (out > K)  # (huge unsigned values wrap in int64)
    if bad.any():
        i = tuple(int(v) for v in np.argwhere(bad)[0])
        where = i[0] if len(i) == 1 else i
        raise InvalidInputError(f"{name} must be integers in [0, {K}], got {arr[i].item()!r} at index {where}")
    return out


def priority_text(bounds: tuple[float, float], cut: float) -> str:
    """What one continuous priority action must be, for error messages."""
    return f"a finite priority in [{bounds[0]:g}, {bounds[1]:g}] (silent below {cut:g})"


def _describe_value(value: Any) -> str:
    """``value`` for an error message: its repr (shortened) and, unless plain, its type or shape."""
    text = repr(value)
    text = text if len(text) <= 60 else text[:57] + "..."
    if isinstance(value, np.ndarray):
        return f"{text} (shape {value.shape}, dtype {value.dtype})"
    return f"{text} ({type(value).__name__})"


def backoff_text(bounds: tuple[float, float], B: int) -> str:
    """What one continuous backoff action must be, for error messages."""
    return f"a finite backoff in [{bounds[0]:g}, {bounds[1]:g}] (a fraction of the B = {B} mini-slots; silent below 0)"


def priority_action(value: Any, bounds: tuple[float, float], cut: float, name: str, text: str | None = None) -> float:
    """One continuous priority action (``action_mode="priority"``, no classes) as a float: a
    finite number, a scalar or a shape-``(1,)`` array, inside ``bounds``. ``text``: what the
    action must be in the error message (default :func:`priority_text`; the backoff action
    passes :func:`backoff_text`).

    Raises:
        ValueError: anything else, naming ``name``, the allowed range and the value.
    """
    low, high = bounds
    if text is None:
        text = priority_text(bounds, cut)
    arr = value if isinstance(value, np.ndarray) else None
    if arr is None and isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool):
        arr = np.asarray(value)
    if arr is None or arr.dtype.kind not in "iuf" or arr.shape not in ((), (1,)):
        raise InvalidInputError(
            f"{name} must be {text}: a number or an array of shape (1,), got {_describe_value(value)}"
        )
    v = float(arr.reshape(()))
    if not low <= v <= high:  # NaN fails too
        raise InvalidInputError(f"{name} must be {text}, got {v!r}")
    return v


def priority_actions(
    actions: Any, shape: tuple[int, ...], bounds: tuple[float, float], name: str = "actions", what: str = "priorities"
) -> np.ndarray:
    """A batch of continuous priority actions of ``shape`` (or ``shape + (1,)``) as a float64
    array of ``shape`` (a new array), finite and inside ``bounds`` (``what``: the actions'
    name in the error messages, ``"backoffs"`` for the backoff action).

    Raises:
        ValueError: a non-numeric dtype, a wrong shape, or a value outside ``bounds`` (NaN
            included), naming the first offending index.
    """
    low, high = bounds
    arr = np.asarray(actions)
    if arr.dtype.kind not in "iuf":
        raise InvalidInputError(
            f"{name} must be finite {what} in [{low:g}, {high:g}], got dtype {arr.dtype} in {_describe_value(actions)}"
        )
    if arr.shape not in (shape, (*shape, 1)):
        raise InvalidInputError(f"{name} must have shape {shape} or {(*shape, 1)}, got shape {arr.shape}")
    out = arr.astype(np.float64).reshape(shape)
    bad = ~((out >= low) & (out <= high))  # NaN is bad too
    if bad.any():
        i = tuple(int(v) for v in np.argwhere(bad)[0])
        where = i[0] if len(i) == 1 else i
        raise InvalidInputError(
            f"{name} must be finite {what} in [{low:g}, {high:g}], got {float(out[i])!r} at index {where}"
        )
    return out


def reset_offsets(
    options: Mapping[str, Any] | None, config: NetworkConfig, n_networks: int = 1, *, unknown: str = "raise"
) -> np.ndarray | None:
    """Validate ``reset(options=...)`` and return the ``(N, M)`` ``offsets`` option (``None``: default).

    ``offsets`` must be ``M`` integers in ``[0, T)`` (or ``(N, M)`` for ``N`` networks) and
    only applies to asynchronous networks.

    Args:
        options: the reset options.
        config: the network.
        n_networks: ``N``.
        unknown: ``"raise"`` (ValueError) or ``"warn"`` (UserWarning, the option is ignored)
            for option names other than :data:`RESET_OPTIONS`. The PettingZoo env warns:
            PettingZoo's own API tests call ``reset(options={"options": 1})``.

    Raises:
        ValueError: ``options`` is not a mapping, names an unknown option (``unknown="raise"``),
            or ``offsets`` is invalid; the message names the option.
    """
    if options is None:
        return None
    if not isinstance(options, Mapping):
        raise InvalidInputError(f"reset options must be a dict, got {type(options).__name__}")
    names = sorted(str(k) for k in options if k not in RESET_OPTIONS)
    if names:
        message = f"unknown reset option(s) {names}; the options are {list(RESET_OPTIONS)}"
        if unknown == "raise":
            raise InvalidInputError(message)
        warnings.warn(message + " (ignored)", UserWarning, stacklevel=3)
    offsets = options.get("offsets")
    if offsets is None:
        return None
    ch = config.channel
    if ch.synchronous:
        raise InvalidInputError(
            "reset option 'offsets' needs an asynchronous network (ChannelConfig.T set); this network is synchronous"
        )
    return validate_offsets(offsets, config.M, n_networks, ch.frame, "reset option 'offsets'").T  # (N, M)
