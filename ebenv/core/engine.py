"""The batched network engine: N independent networks of M loops, in numpy arrays.

This is the only simulator in ebenv; the environments and the Monte-Carlo evaluator are thin
adapters over it. It follows Section II of the paper:

* plant ``x_{k+1} = A x_k + B u_k + w_k``;
* dual predictor: the sensor runs a copy of the observer, so it knows the scheduler input
  ``x_k - xhat_{F,k}`` (memory-limited prediction error, ``Eq:PredEst``) and the prior
  estimation error ``x_k - xhat_{k|k-1}``;
* the trigger decides ``gamma_k`` (event or not) from the observation;
* p-persistent CSMA over the loop's ``R`` slots: a loop with an event transmits in each of its
  remaining slots with probability ``p_alpha[r]`` until it is alone in a slot; two or more in a
  slot collide and all fail; a packet alone in its slot is lost with probability ``p_loss``;
  an explicit ACK tells the sensor whether it was delivered (``delta_k``);
* observer ``xhat_{k|k} = x_k`` on delivery, else ``A xhat_{k-1|k-1} + B u_{k-1}``; controller
  ``u_k = -L xhat_{k|k}`` with the LQR gain; stage cost ``x'Q1x + u'Q2u``.

Time. One :meth:`NetworkEngine.step` is one frame: in synchronous mode every loop samples at
the frame start and its ``R`` attempts take slots ``0 .. R-1``; in asynchronous mode (frame of
``T`` slots) loop ``j`` samples at slot ``o_j`` of the frame and its attempts take the ``R``
slots that start there, spilling into the next frame when ``o_j + R > T``. A loop's period
*closes* (observer, controller, cost, plant update) in the slot of its last attempt.

Layout. Internally every per-loop array is ``(M, N, ...)`` (loop-major, networks contiguous),
which makes the per-slot collision count a fast reduction; the public views are ``(N, M)``.
Loops of different state dimension are zero-padded to the largest (the padding stays zero).
All randomness comes from one ``numpy.random.Generator`` (:attr:`NetworkEngine.rng`, reseeded
in place by ``reset(seed)``): the same seed gives the same trajectory, bit for bit.

Divergence. A loop *diverges* when a period closes with ``|x|^2``, ``|eps|^2`` or (memory
``F > 1``) ``|s|^2`` not finite or at least ``divergence_bound`` (default
:data:`DIVERGENCE_BOUND` ``= 1e10``). From then on the loop is *frozen*: its ``x``, ``eps`` and
``s`` keep their last values (all below the bound, so observations and costs stay finite and
no floating-point overflow occurs), while it keeps sampling and contending on the channel.
:attr:`NetworkEngine.diverged` and :attr:`NetworkEngine.diverged_at` say which loops and when;
``StepResult.diverged`` is set from the first divergence on. The check costs one dot product
over the new state and frame while nothing has diverged.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ebenv.config import NetworkConfig
from ebenv.control import lqr, noise_factor
from ebenv.core.observation import Observation, ObservationSpec

__all__ = ["DIVERGENCE_BOUND", "Decisions", "DivergenceWarning", "NetworkEngine", "StepResult", "validate_offsets"]

#: Default bound on the squared norms ``|x|^2``, ``|eps|^2``, ``|s|^2`` beyond which a loop is
#: declared diverged: far above any stable run, and small enough that states, float32
#: observations and costs stay finite.
DIVERGENCE_BOUND = 1e10


class DivergenceWarning(RuntimeWarning):
    """A loop's state left the divergence bound: its LQG cost is infinite (see :mod:`ebenv.core.engine`)."""


#: A step's decisions: a ``(N, M)`` boolean array, or a function of the observation returning one.
Decisions = np.ndarray | Callable[[Observation], np.ndarray]


@dataclass
class StepResult:
    """What happened in one frame. Arrays are ``(N, M)`` views, valid until the next step.

    In synchronous mode every loop's period closes in the frame it starts. In asynchronous
    mode a period whose attempts spill into the next frame closes there; ``closed`` marks the
    loops whose period closed in this frame, and the per-period fields describe that period.

    Attributes:
        closed: periods closed in this frame, or ``None`` when all loops closed one.
        cost: stage cost ``x'Q1x + u'Q2u`` of the closed period (0 where none closed).
        event: the closed period was an event (``gamma = 1``).
        delivered: it was delivered (``delta = 1``).
        decision_delay: ``d_{k-1}`` at the decision (periods since the last delivery); the
            memory index is ``memory_index = min(decision_delay, F)``.
        delay: ``d_k`` after the period's outcome (0 on delivery).
        stage_attempts: ``(R, N)`` attempts in stage r during this frame, per network.
        stage_collisions: ``(R, N)`` collided attempts in stage r during this frame, per network.
        attempts: number of transmissions the loop made in that period (computed on access).
        collisions: how many of them collided (computed on access).
        delivery_slot: the stage (1..R) that delivered, 0 if none (computed on access).
        diverged: ``None`` while no loop of any network has diverged; from then on the ``(N, M)``
            mask of diverged (frozen) loops.
    """

    closed: np.ndarray | None
    cost: np.ndarray
    event: np.ndarray
    delivered: np.ndarray
    decision_delay: np.ndarray
    delay: np.ndarray
    stage_attempts: np.ndarray
    stage_collisions: np.ndarray
    details: Callable[[], dict[str, np.ndarray]] = field(repr=False)
    memory: int | None = None
    diverged: np.ndarray | None = None

    @property
    def memory_index(self) -> np.ndarray:
        """``m = min(d_{k-1}, F)`` at the decision."""
        return self.decision_delay if self.memory is None else np.minimum(self.decision_delay, self.memory)

    @property
    def attempts(self) -> np.ndarray:
        return self.details()["attempts"]

    @property
    def collisions(self) -> np.ndarray:
        return self.details()["collisions"]

    @property
    def delivery_slot(self) -> np.ndarray:
        return self.details()["delivery_slot"]


def validate_offsets(offsets: object, M: int, N: int, T: int, name: str = "offsets") -> np.ndarray:
    """Check sampling offsets and return them as an ``(M, N)`` int64 array.

    Args:
        offsets: ``(M,)`` (the same for every network) or ``(N, M)`` integers in ``[0, T)``;
            integral floats such as ``2.0`` are accepted, ``0.7``, bools and strings are not.
        M, N, T: loops, networks, frame length.
        name: how the value is named in error messages.

    Raises:
        ValueError: naming ``name`` and what is wrong.
    """
    arr = np.asarray(offsets)
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"{name} must be integers in [0, T = {T}), got {offsets!r}")
    if arr.dtype.kind == "f":
        bad = ~np.isfinite(arr) | (arr != np.floor(arr))
        if np.any(bad):
            raise ValueError(f"{name} must be integers in [0, T = {T}), got {arr[bad].ravel()[0]!r}")
    shapes = [(M,), (N, M)] if N > 1 else [(M,), (1, M)]
    if arr.shape not in shapes:
        want = " or ".join(str(sh) for sh in shapes)
        raise ValueError(f"{name} must have shape {want} (one per loop), got shape {arr.shape}")
    if arr.size and (arr.min() < 0 or arr.max() >= T):
        raise ValueError(f"{name} must be in [0, T = {T}), got {arr.min() if arr.min() < 0 else arr.max()!r}")
    off = arr.astype(np.int64)
    return np.broadcast_to(off.T if off.ndim == 2 else off[:, None], (M, N)).copy()


def _norm(mats: np.ndarray) -> float:
    """Largest spectral norm of a stack of matrices."""
    return float(max(np.linalg.norm(m, 2) for m in mats)) if len(mats) else 0.0


def _pad(mats: list[np.ndarray], rows: int, cols: int) -> np.ndarray:
    out = np.zeros((len(mats), rows, cols))
    for j, mat in enumerate(mats):
        out[j, : mat.shape[0], : mat.shape[1]] = mat
    return out


class NetworkEngine:
    """N independent copies of a network, stepped together one frame at a time.

    Args:
        config: the network.
        n_networks: batch size ``N >= 1``.
        seed: seed of the engine's ``numpy.random.Generator`` (``None``: fresh entropy).
        divergence_bound: a loop diverges (and is frozen) when ``|x|^2``, ``|eps|^2`` or
            ``|s|^2`` reaches this value or is not finite (default :data:`DIVERGENCE_BOUND`).

    Use :meth:`reset`, then alternate :meth:`observation` and :meth:`step`.
    """

    def __init__(
        self,
        config: NetworkConfig,
        n_networks: int = 1,
        seed: int | None = None,
        *,
        divergence_bound: float = DIVERGENCE_BOUND,
    ) -> None:
        if not isinstance(config, NetworkConfig):
            raise ValueError(f"config must be a NetworkConfig, got {type(config).__name__}")
        if isinstance(n_networks, bool) or not isinstance(n_networks, int | np.integer) or n_networks < 1:
            raise ValueError(f"n_networks must be an integer >= 1, got {n_networks!r}")
        if (
            isinstance(divergence_bound, bool)
            or not isinstance(divergence_bound, int | float | np.integer | np.floating)
            or not np.isfinite(divergence_bound)
            or not 0 < divergence_bound <= 1e30
        ):
            raise ValueError(f"divergence_bound must be a number in (0, 1e30], got {divergence_bound!r}")
        self.config = config
        self.divergence_bound = float(divergence_bound)
        self.N = int(n_networks)
        self.M = M = config.M
        self.n = n = config.n_max
        self.m = m = config.m_max
        ch = config.channel
        self.R = ch.R
        self.frame = ch.frame
        self.synchronous = ch.synchronous
        self.F = config.memory
        self.p_loss = ch.p_loss
        self.spec = ObservationSpec(n=n, memory=self.F, R=self.R)
        self._p_alpha = np.asarray(ch.p_alpha, dtype=np.float32)

        loops = config.loops
        gains = [lqr(loop)[1] for loop in loops]
        self._A = _pad([lp.A for lp in loops], n, n)
        self._B = _pad([lp.B for lp in loops], n, m)
        self._L = _pad(gains, m, n)
        self._Wf = _pad([noise_factor(lp.W) for lp in loops], n, n)
        self._X0f = _pad([noise_factor(lp.X0) for lp in loops], n, n)
        self._Q1 = _pad([lp.Q1 for lp in loops], n, n)
        self._Q2 = _pad([lp.Q2 for lp in loops], m, m)
        F = self.F if self.F is not None else 1
        with np.errstate(over="ignore", invalid="ignore"):
            self._AF = np.stack([np.linalg.matrix_power(a, F) for a in self._A])
        self._check_s = self.F is not None and self.F > 1  # otherwise s is eps or w
        self._safe = self._overflow_safe()
        self.scalar = n == 1 and m == 1
        self._has_q2 = bool(np.any(self._Q2 != 0))
        self._cnt_dtype = np.uint8 if M < 255 else np.uint32
        #: the engine's only random generator; ``reset(seed)`` reseeds this same object.
        self.rng = np.random.default_rng(seed)
        self.k = 0
        #: when True, ``slot_codes`` holds what each loop of network 0 did in each slot of the
        #: last frame (codes of :mod:`ebenv.envs.render`); for rendering only.
        self.record_slots = False
        self.slot_codes = np.zeros((self.frame, M), dtype=np.uint8)
        self.reset(seed)

    def _overflow_safe(self) -> bool:
        """Whether one period from states inside the divergence bound stays far from overflow.

        When not (absurd matrices), the engine computes under ``np.errstate(over/invalid="ignore")``
        and relies on the divergence check alone.
        """
        r = np.sqrt(self.divergence_bound)
        gain = _norm(self._L)
        noise = 20.0 * max(_norm(self._Wf), _norm(self._X0f)) * (1.0 + _norm(self._AF))
        state = r * (_norm(self._A) + 2.0 * _norm(self._B) * gain + 1.0) + noise
        cost = (_norm(self._Q1) + _norm(self._Q2) * 4.0 * gain * gain) * (state * state + r * r)
        return bool(np.isfinite(self._AF).all() and state < 1e100 and cost < 1e250)

    # ------------------------------------------------------------------ linear algebra helpers

    def _mat(self, mats: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Apply one matrix per loop: ``mats (M, a, b)`` to ``v (M, N, b)`` -> ``(M, N, a)``."""
        if mats.shape[1] == 1 and mats.shape[2] == 1:
            return mats * v
        return np.matmul(v, mats.transpose(0, 2, 1))

    def _quad(self, mats: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``v' Q v`` per loop and network: ``(M, N)``."""
        if mats.shape[1] == 1:
            return mats[:, :, 0] * (v[..., 0] * v[..., 0])
        return np.einsum("mni,mij,mnj->mn", v, mats, v)

    def _gauss(self, factor: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """``factor @ z`` per loop for standard normal ``z``, into ``out`` when given."""
        if out is None:
            return self._mat(factor, self.rng.standard_normal((self.M, self.N, self.n)))
        self.rng.standard_normal(out=out)
        if self.scalar:
            out *= factor
            return out
        out[...] = self._mat(factor, out)
        return out

    # ------------------------------------------------------------------ reset

    def reset(self, seed: int | None = None, offsets: np.ndarray | None = None) -> None:
        """Start every network afresh: ``x_0 ~ N(0, X0)``, a delivery assumed at ``k = -1``.

        Args:
            seed: reseed the generator (``None`` keeps drawing from the current one).
            offsets: asynchronous mode: ``(N, M)`` or ``(M,)`` sampling offsets; default the
                configured ones, else uniform in ``[0, T)`` per network and loop.
        """
        if seed is not None:
            self._reseed(seed)
        M, N, n, R = self.M, self.N, self.n, self.R
        self.k = 0
        self._closing_period = 0
        if self.synchronous:
            self.offsets = np.zeros((M, N), dtype=np.int64)
        else:
            if offsets is None and self.config.channel.offsets is not None:
                offsets = np.asarray(self.config.channel.offsets)
            if offsets is None:
                self.offsets = self.rng.integers(0, self.frame, size=(M, N))
            else:
                self.offsets = validate_offsets(offsets, M, N, self.frame)
        x0 = self._gauss(self._X0f)
        # x, eps and s live in one block, so that one dot product checks all three for divergence
        self._state_block = np.empty((3, M, N, n))
        self._state_flat = self._state_block.reshape(-1)
        self.x, self.eps, self.s = self._state_block  # views
        self.x[...] = x0
        self.eps[...] = x0  # prior estimation error x_k - xhat_{k|k-1}
        self.s[...] = x0  # scheduler input x_k - xhat_{F,k}
        F = self.F
        if F is not None and F > 1:
            self._ring = np.zeros((F, M, N, n))
            self._ring[(-1) % F] = x0  # x_0 plays the role of w_{-1}
        self.d = np.zeros((M, N), dtype=np.int64)  # d_{k-1}: periods since the last delivery
        self.last_outcome = np.zeros((M, N), dtype=np.int8)
        self.last_busy = np.zeros((M, N), dtype=np.float32)
        # registers of the period in flight
        self.event = np.zeros((M, N), dtype=bool)
        self.active = np.zeros((M, N), dtype=bool)
        self.delivered = np.zeros((M, N), dtype=bool)
        self.attempts = np.zeros((M, N), dtype=np.uint8)
        self.collisions = np.zeros((M, N), dtype=np.uint8)
        self.delivery_slot = np.zeros((M, N), dtype=np.uint8)
        self.busy_count = np.zeros((M, N), dtype=np.uint8)
        self.decision_delay = np.zeros((M, N), dtype=np.int64)
        self.w = np.zeros((M, N, n))  # the noise of the period in flight
        self.since = np.full((M, N), R, dtype=np.int64)  # slots since the sample (>= R: idle)
        self._details_stale = False
        self._busy_from_record = False
        self._groups = None if self.synchronous else [self.offsets == s for s in range(self.frame)]
        self._diverged = np.zeros((M, N), dtype=bool)
        self._diverged_at = np.full((M, N), -1, dtype=np.int64)
        self._any_diverged = False
        self._flag_initial_divergence(None)

    def _reseed(self, seed: int) -> None:
        """Reseed :attr:`rng` in place (the same object), as ``default_rng(seed)`` would start."""
        fresh = np.random.default_rng(seed)
        if type(self.rng.bit_generator) is type(fresh.bit_generator):
            self.rng.bit_generator.state = fresh.bit_generator.state
        else:
            self.rng = fresh

    def _flag_initial_divergence(self, networks: np.ndarray | None) -> None:
        """Mark loops whose initial state ``x_0`` is already outside the bound (period 0)."""
        bad = self._out_of_bound(self.x)
        if networks is not None:
            bad &= networks[None, :]
        if bad.any():
            self._diverged |= bad
            self._diverged_at[bad] = self.k
            self._any_diverged = True

    def reset_networks(self, networks: np.ndarray) -> None:
        """Start only the networks in the ``(N,)`` boolean mask ``networks`` afresh.

        The other networks are untouched. The reset networks get a fresh ``x_0`` (and fresh
        offsets unless configured) drawn from :attr:`rng`, and no period in flight. The frame
        counter ``k`` (``Observation.step``) is shared and keeps counting. Used by the VecEnv to
        restart a network in which a loop diverged.
        """
        sel = np.asarray(networks, dtype=bool).reshape(self.N)
        count = int(sel.sum())
        if count == 0:
            return
        M, n, R = self.M, self.n, self.R
        if self.synchronous:
            self._sensed_busy()  # materialise the busy fractions of the other networks
            self._slot_details()
        elif self.config.channel.offsets is None:
            self.offsets[:, sel] = self.rng.integers(0, self.frame, size=(M, count))
            self._groups = [self.offsets == s for s in range(self.frame)]
        x0 = self._mat(self._X0f, self.rng.standard_normal((M, count, n)))
        for arr in (self.x, self.eps, self.s):
            arr[:, sel] = x0
        F = self.F
        if F is not None and F > 1:
            self._ring[:, :, sel] = 0.0
            self._ring[(self.k - 1) % F][:, sel] = x0
        for reg in (
            self.d,
            self.last_outcome,
            self.last_busy,
            self.event,
            self.active,
            self.delivered,
            self.attempts,
            self.collisions,
            self.delivery_slot,
            self.busy_count,
            self.decision_delay,
        ):
            reg[:, sel] = 0
        self.w[:, sel] = 0.0
        self.since[:, sel] = R
        self._diverged[:, sel] = False
        self._diverged_at[:, sel] = -1
        self._any_diverged = bool(self._diverged.any())
        self._flag_initial_divergence(sel)

    # ------------------------------------------------------------------ divergence

    @property
    def diverged(self) -> np.ndarray:
        """``(N, M)`` mask of the loops that diverged (and are frozen) since their reset."""
        return self._diverged.T

    @property
    def diverged_at(self) -> np.ndarray:
        """``(N, M)`` first period ``k`` whose state ``x_k`` (or ``eps_k``, ``s_k``) was out of
        bounds, ``-1`` for loops that did not diverge."""
        return self._diverged_at.T

    def _out_of_bound(self, *arrays: np.ndarray) -> np.ndarray:
        """``(M, N)`` mask: some squared norm is not finite or ``>= divergence_bound``."""
        bad = np.zeros((self.M, self.N), dtype=bool)
        with np.errstate(over="ignore", invalid="ignore"):
            for arr in arrays:
                bad |= ~(np.einsum("mni,mni->mn", arr, arr) < self.divergence_bound)
        return bad

    def _within_bound(self) -> bool:
        """Fast check on the new state in the scratch block: ``|x|^2 + |eps|^2 + |s|^2`` summed
        over every loop and network is below the bound (then every loop is).

        False on NaN, inf or a large sum, and the per-loop check of :meth:`_guard` decides.
        One dot product over one contiguous block.
        """
        v = self._scratch_flat
        return bool(v @ v < self.divergence_bound)

    def _guard(self, new: dict[str, np.ndarray], mask: np.ndarray | None) -> None:
        """Flag loops whose new state is out of bounds and keep every diverged loop frozen.

        ``new`` holds the next state of the closing loops (``mask``; None: all); for diverged
        loops it is overwritten with their current (last in-bound) state. Called only when
        :meth:`_within_bound` fails or some loop has diverged.
        """
        arrays = (new["x"], new["eps"], new["s"]) if self._check_s else (new["x"], new["eps"])
        bad = self._out_of_bound(*arrays)
        if mask is not None:
            bad &= mask
        fresh = bad & ~self._diverged
        if fresh.any():
            period = self.k if self.synchronous else self._closing_period
            self._diverged |= fresh
            self._diverged_at[fresh] = period + 1
            self._any_diverged = True
        if not self._any_diverged:
            return
        frozen = self._diverged[..., None]
        np.copyto(new["x"], self.x, where=frozen)
        np.copyto(new["eps"], self.eps, where=frozen)
        np.copyto(new["s"], self.s, where=frozen)

    # ------------------------------------------------------------------ observation

    def observation(self) -> Observation:
        """What every sensor knows before its next sample.

        In asynchronous mode a loop whose attempts are still in flight at the end of the frame
        reports the outcome of the attempts made so far, as if its remaining ones (in the next
        frame) fail: it decides its next sample before it learns their outcome.
        """
        fields = {
            "pred_error": self.s,
            "est_error": self.eps,
            "delay": self.d,
            "outcome": self.last_outcome,
            "busy": self.last_busy,
        }
        if not self.synchronous:
            in_flight = self.since < self.R
            if self._any_diverged:
                in_flight &= ~self._diverged  # frozen loops show their frozen state
            if in_flight.any():
                # loops in flight at a frame end started in it (period k - 1 once k was advanced);
                # during a frame (a callable deciding) the values of in-flight loops other than
                # the ones sampling are provisional and unused.
                self._closing_period = self.k - 1
                if self._safe:
                    new = self._close_values()
                else:
                    with np.errstate(over="ignore", invalid="ignore"):
                        new = self._close_values()
                for key, name in (
                    ("s", "pred_error"),
                    ("eps", "est_error"),
                    ("d", "delay"),
                    ("outcome", "outcome"),
                    ("busy", "busy"),
                ):
                    cur = fields[name]
                    mask = in_flight[..., None] if cur.ndim == 3 else in_flight
                    fields[name] = np.where(mask, new[key], cur)
        views: dict = {k: (v.transpose(1, 0, 2) if v.ndim == 3 else v.T) for k, v in fields.items()}
        if self.synchronous:
            views["busy"] = self._sensed_busy  # derived from the slot record when first read
        return Observation(self.spec, rng=self.rng, step=self.k, fields=views)

    def state_views(self) -> dict[str, np.ndarray]:
        """``(N, M, ...)`` views of the plant state, the controller's estimate error and delay."""
        return {"x": self.x.transpose(1, 0, 2), "est_error": self.eps.transpose(1, 0, 2), "delay": self.d.T}

    # ------------------------------------------------------------------ step

    def _decide(self, decisions: Decisions) -> np.ndarray:
        value = decisions(self.observation()) if callable(decisions) else decisions
        arr = np.asarray(value)
        if arr.shape != (self.N, self.M):
            arr = arr.reshape(self.N, self.M) if arr.size == self.N * self.M else None
            if arr is None:
                raise ValueError(f"decisions must have shape (N, M) = ({self.N}, {self.M}), got {np.shape(value)}")
        return np.array(arr.T, dtype=bool, order="C")  # a copy: the caller may reuse its array

    def step(self, decisions: Decisions) -> StepResult:
        """Advance every network by one frame.

        Args:
            decisions: ``(N, M)`` booleans (True: the loop's sample in this frame is an event),
                or a function ``Observation -> (N, M)`` evaluated at each sampling instant
                (asynchronous mode calls it once per distinct offset, with the exact state).
        """
        run = self._step_sync if self.synchronous else self._step_async
        if self._safe:
            result = run(decisions)
        else:
            with np.errstate(over="ignore", invalid="ignore"):
                result = run(decisions)
        if self._any_diverged:
            result.diverged = self._diverged.T
        self.k += 1
        return result

    def _start(self, group: np.ndarray | None, dec: np.ndarray) -> None:
        """Sample: loops in ``group`` (None: all) start a period with decisions ``dec``."""
        if group is None:
            self.event = dec
            np.copyto(self.active, dec)
            np.copyto(self.decision_delay, self.d)
            for reg in (self.delivered, self.attempts, self.collisions, self.delivery_slot, self.busy_count):
                reg.fill(0)
            self.since.fill(0)
        else:
            np.copyto(self.event, dec, where=group)
            np.copyto(self.active, dec, where=group)
            np.copyto(self.decision_delay, self.d, where=group)
            for reg in (self.delivered, self.attempts, self.collisions, self.delivery_slot, self.busy_count):
                np.copyto(reg, 0, where=group, casting="unsafe")
            np.copyto(self.since, 0, where=group)

    def _contend(
        self,
        slot: int,
        att: np.ndarray,
        u_loss: np.ndarray | None,
        stage: int | np.ndarray,
        stage_attempts: np.ndarray,
        stage_collisions: np.ndarray,
    ) -> None:
        """Resolve slot ``slot`` of the frame, in which the loops ``att`` (M, N) transmit."""
        att_u8 = att.view(np.uint8)
        cnt = np.add.reduce(att_u8, axis=0, dtype=self._cnt_dtype)
        alone = att & (cnt == 1)
        if u_loss is not None:
            alone &= u_loss >= self.p_loss
        collided = att & (cnt >= 2)
        if self.record_slots:
            code = np.where(cnt[0] > att_u8[:, 0], 1, 0)
            code = np.where(att[:, 0], 4, code)
            code = np.where(collided[:, 0], 3, code)
            self.slot_codes[slot] = np.where(alone[:, 0], 2, code)
        self.delivered |= alone
        self.active ^= alone
        self.attempts += att_u8
        self.collisions += collided.view(np.uint8)
        self.busy_count += (cnt > att_u8).view(np.uint8)
        if isinstance(stage, int):
            self.delivery_slot += alone.view(np.uint8) * np.uint8(stage + 1)
            stage_attempts[stage] += cnt
            stage_collisions[stage] += np.where(cnt >= 2, cnt, 0).astype(stage_collisions.dtype)
        else:
            np.copyto(self.delivery_slot, (stage + 1).astype(np.uint8), where=alone)
            for r in range(self.R):
                at_r = stage == r
                stage_attempts[r] += np.add.reduce((att & at_r).view(np.uint8), axis=0, dtype=np.int64)
                stage_collisions[r] += np.add.reduce((collided & at_r).view(np.uint8), axis=0, dtype=np.int64)

    def _step_sync(self, decisions: Decisions) -> StepResult:
        """One synchronous frame: every loop samples, then slots 1..R are contended in order.

        Only the sequential part (who is still contending in slot r) runs slot by slot; the
        bookkeeping (attempts, collisions, sensing, delivery slot) is done for all slots at once.
        """
        M, N, R = self.M, self.N, self.R
        dec = self._decide(decisions)
        self._gauss(self._Wf, out=self.w)
        self.event = dec
        np.copyto(self.active, dec)
        np.copyto(self.decision_delay, self.d)
        if not hasattr(self, "_u"):
            self._u = np.empty((R, M, N), dtype=np.float32)
            self._u_loss = np.empty((R, M, N), dtype=np.float32) if self.p_loss > 0 else None
            self._att = np.empty((R, M, N), dtype=bool)
            self._alone = np.empty((R, M, N), dtype=bool)
            self._cnt = np.empty((R, N), dtype=self._cnt_dtype)
            self._slot_weights = np.arange(1, R + 1, dtype=np.uint8)[:, None, None]
        u = self.rng.random(out=self._u, dtype=np.float32)
        u_loss = None if self._u_loss is None else self.rng.random(out=self._u_loss, dtype=np.float32)
        att, alone, cnt, active = self._att, self._alone, self._cnt, self.active
        np.less(u, self._p_alpha[:, None, None], out=att)
        if u_loss is not None:
            kept = u_loss >= self.p_loss
        for r in range(R):
            att_r = att[r]
            att_r &= active
            c = np.add.reduce(att_r.view(np.uint8), axis=0, dtype=self._cnt_dtype, out=cnt[r])
            a_r = np.logical_and(att_r, c == 1, out=alone[r])
            if u_loss is not None:
                a_r &= kept[r]
            active ^= a_r
        np.logical_or.reduce(alone, axis=0, out=self.delivered)
        self._details_stale = True  # attempts, collisions, sensing: computed from the record on demand
        multi = cnt >= 2
        stage_attempts = cnt.astype(np.int64)
        stage_collisions = stage_attempts * multi
        if self.record_slots:
            att_u8 = att.view(np.uint8)
            collided = att & multi[:, None, :]
            for r in range(R):
                code = np.where(cnt[r, 0] > att_u8[r, :, 0], 1, 0)
                code = np.where(att[r, :, 0], 4, code)
                code = np.where(collided[r, :, 0], 3, code)
                self.slot_codes[r] = np.where(alone[r, :, 0], 2, code)
        closed = self._close(None)
        return self._result(None, closed, stage_attempts, stage_collisions)

    def _slot_details(self) -> None:
        """Fill the per-period registers (attempts, collisions, busy slots, delivery slot) from
        the last synchronous frame's slot record, once."""
        if not self._details_stale:
            return
        att, alone, cnt = self._att, self._alone, self._cnt
        att_u8 = att.view(np.uint8)
        np.add.reduce(att_u8, axis=0, out=self.attempts)
        collided = att & (cnt >= 2)[:, None, :]
        np.add.reduce(collided.view(np.uint8), axis=0, out=self.collisions)
        np.add.reduce((cnt[:, None, :] > att_u8).view(np.uint8), axis=0, out=self.busy_count)
        np.add.reduce(alone.view(np.uint8) * self._slot_weights, axis=0, out=self.delivery_slot)
        self._details_stale = False

    def _details(self) -> dict[str, np.ndarray]:
        self._slot_details()
        return {"attempts": self.attempts.T, "collisions": self.collisions.T, "delivery_slot": self.delivery_slot.T}

    def _sensed_busy(self) -> np.ndarray:
        """``(N, M)`` fraction of the last period's slots in which another loop transmitted."""
        if self.synchronous and self._busy_from_record:
            self._slot_details()
            np.multiply(self.busy_count, np.float32(1.0 / self.R), out=self.last_busy)
            self._busy_from_record = False
        return self.last_busy.T

    def _step_async(self, decisions: Decisions) -> StepResult:
        M, N, R, T = self.M, self.N, self.R, self.frame
        assert self._groups is not None
        fixed = None if callable(decisions) else self._decide(decisions)
        w_frame = self._gauss(self._Wf)
        stage_attempts = np.zeros((R, N), dtype=np.int64)
        stage_collisions = np.zeros((R, N), dtype=np.int64)
        closed_mask = np.zeros((M, N), dtype=bool)
        closed_vals: dict[str, np.ndarray] = {}
        for slot in range(T):
            group = self._groups[slot]
            if group.any():
                dec = fixed if fixed is not None else self._decide(decisions)
                self._start(group, dec)
                np.copyto(self.w, w_frame, where=group[..., None])
            in_window = self.since < R
            if self.record_slots:
                self.slot_codes[slot] = 0
            if in_window.any():
                u = self.rng.random((M, N), dtype=np.float32)
                p = self._p_alpha[np.minimum(self.since, R - 1)]
                att = self.active & in_window & (u < p)
                u_loss = self.rng.random((M, N), dtype=np.float32) if self.p_loss > 0 else None
                self._contend(slot, att, u_loss, self.since, stage_attempts, stage_collisions)
                closing = in_window & (self.since == R - 1)
                if closing.any():
                    vals = self._close(closing)
                    closed_mask |= closing
                    for key, val in vals.items():
                        if key not in closed_vals:
                            closed_vals[key] = np.zeros_like(val)
                        np.copyto(closed_vals[key], val, where=closing)
            self.since += 1
        if not closed_vals:
            zero = np.zeros((M, N))
            closed_vals = {
                "cost": zero,
                "event": zero.astype(bool),
                "delivered": zero.astype(bool),
                "attempts": zero.astype(np.uint8),
                "collisions": zero.astype(np.uint8),
                "delivery_slot": zero.astype(np.uint8),
                "decision_delay": zero.astype(np.int64),
                "delay": zero.astype(np.int64),
            }
        return self._result(closed_mask, closed_vals, stage_attempts, stage_collisions)

    def _result(
        self,
        closed: np.ndarray | None,
        vals: dict[str, np.ndarray],
        stage_attempts: np.ndarray,
        stage_collisions: np.ndarray,
    ) -> StepResult:
        if closed is None:
            details = self._details
        else:
            fixed = {k: vals[k].T for k in ("attempts", "collisions", "delivery_slot")}

            def details() -> dict[str, np.ndarray]:
                return fixed

        return StepResult(
            closed=None if closed is None else closed.T,
            cost=vals["cost"].T,
            event=vals["event"].T,
            delivered=vals["delivered"].T,
            decision_delay=vals["decision_delay"].T,
            delay=vals["delay"].T,
            stage_attempts=stage_attempts,
            stage_collisions=stage_collisions,
            details=details,
            memory=self.F,
        )

    # ------------------------------------------------------------------ closing a period

    def _scratch(self) -> dict[str, np.ndarray]:
        """Preallocated outputs of :meth:`_close_values` (reused: no allocation per step)."""
        if not hasattr(self, "_buf"):
            M, N, n = self.M, self.N, self.n
            block = np.empty((3, M, N, n))  # x, eps, s: swapped with the state block in sync mode
            self._scratch_flat = block.reshape(-1)
            self._buf = {
                "block": block,
                "x": block[0],
                "eps": block[1],
                "s": block[2],
                "d": np.empty((M, N), dtype=np.int64),
                "outcome": np.empty((M, N), dtype=np.int8),
                "busy": np.empty((M, N), dtype=np.float32),
                "cost": np.empty((M, N)),
                "post": np.empty((M, N, n)),
                "tmp": np.empty((M, N, n)),
                "keep": np.empty((M, N), dtype=bool),
                "full": np.empty((M, N), dtype=bool),
            }
        return self._buf

    def _close_values(self) -> dict[str, np.ndarray]:
        """Observer, controller, cost and plant update of the period in flight, for all loops.

        Returns the next state (``x``, ``eps``, ``s``, ``d``, ``outcome``, ``busy``) and the
        period's ``cost`` in preallocated buffers, without touching the engine's state.
        """
        b = self._scratch()
        deliv = self.delivered
        keep = np.logical_not(deliv, out=b["keep"])
        keep3 = keep[..., None]
        x, w = self.x, self.w
        post = np.multiply(self.eps, keep3, out=b["post"])  # posterior estimation error xtilde_k
        tmp = b["tmp"]
        if self.scalar:
            A, B = self._A, self._B
            np.subtract(x, post, out=tmp)  # xhat_{k|k}
            tmp *= -self._L  # u_k
            cost = np.multiply(x[..., 0], x[..., 0], out=b["cost"])
            cost *= self._Q1[:, :, 0]
            if self._has_q2:
                cost += self._Q2[:, :, 0] * (tmp[..., 0] * tmp[..., 0])
            x_next = np.multiply(B, tmp, out=b["x"])
            x_next += w
            np.multiply(A, x, out=tmp)
            x_next += tmp
            eps_next = np.multiply(A, post, out=b["eps"])
            eps_next += w
        else:
            u = -self._mat(self._L, x - post)
            b["x"][...] = self._mat(self._A, x) + self._mat(self._B, u) + w
            x_next = b["x"]
            eps_next = b["eps"]
            eps_next[...] = self._mat(self._A, post) + w
            cost = b["cost"]
            cost[...] = self._quad(self._Q1, x)
            if self._has_q2:
                cost += self._quad(self._Q2, u)
        F = self.F
        s_next = b["s"]
        if F is None:
            s_next[...] = eps_next
        elif F == 1:
            s_next[...] = w
        else:
            full = np.greater_equal(self.d, F - 1, out=b["full"])
            full &= keep
            w_old = self._ring[self._ring_index()]
            if self.scalar:
                np.multiply(self._A, self.s, out=s_next)
                np.multiply(self._AF, w_old, out=tmp)
            else:
                s_next[...] = self._mat(self._A, self.s)
                tmp[...] = self._mat(self._AF, w_old)
            tmp *= full[..., None]
            s_next -= tmp
            s_next *= keep3  # a delivery restarts the window: s_{k+1} = w_k
            s_next += w
        d_next = np.add(self.d, 1, out=b["d"])
        d_next *= keep
        outcome = np.negative(self.event.view(np.int8), out=b["outcome"])  # -1 event, 0 none
        outcome += deliv.view(np.int8) * np.int8(2)  # delivered: -1 + 2 = 1
        busy = b["busy"]
        if not self.synchronous:  # synchronous mode derives it from the slot record on demand
            np.multiply(self.busy_count, np.float32(1.0 / self.R), out=busy)
        return {"x": x_next, "eps": eps_next, "s": s_next, "d": d_next, "outcome": outcome, "busy": busy, "cost": cost}

    def _ring_index(self) -> int:
        """Ring-buffer slot holding ``w_{k-F}`` for the period being closed now.

        All loops closing in one slot share an offset, hence the same period index: ``k`` if
        their attempts end inside this frame, ``k - 1`` if they spilled over from the last one.
        """
        assert self.F is not None
        k = self.k if self.synchronous else self._closing_period
        return k % self.F

    def _close(self, mask: np.ndarray | None) -> dict[str, np.ndarray]:
        """Commit the closing of the period in flight for loops in ``mask`` (None: all).

        Returns the closed period's values. In synchronous mode they are the engine's own
        registers, valid until the next :meth:`step`.
        """
        if not self.synchronous:
            # the slot position of this close: every closing loop's offset is (slot - R + 1) mod T
            assert mask is not None
            j, n = np.unravel_index(int(np.argmax(mask)), mask.shape)
            spilled = self.offsets[j, n] + self.R > self.frame
            self._closing_period = self.k - 1 if spilled else self.k
        new = self._close_values()
        if self._any_diverged or not self._within_bound():
            self._guard(new, mask)
        F = self.F
        if F is not None and F > 1:
            idx = self._ring_index()
            if mask is None:
                self._ring[idx] = self.w
            else:
                np.copyto(self._ring[idx], self.w, where=mask[..., None])
        if mask is None:
            # swap the state with the scratch buffers (no copy)
            b = self._buf
            b["block"], self._state_block = self._state_block, b["block"]
            self._scratch_flat, self._state_flat = self._state_flat, self._scratch_flat
            for key, attr in (
                ("x", "x"),
                ("eps", "eps"),
                ("s", "s"),
                ("d", "d"),
                ("outcome", "last_outcome"),
            ):
                old = getattr(self, attr)
                setattr(self, attr, b[key])
                b[key] = old
            period_cost = b["cost"]
            delay = self.d
            self._busy_from_record = True
        else:
            m3 = mask[..., None]
            np.copyto(self.x, new["x"], where=m3)
            np.copyto(self.eps, new["eps"], where=m3)
            np.copyto(self.s, new["s"], where=m3)
            np.copyto(self.d, new["d"], where=mask)
            np.copyto(self.last_outcome, new["outcome"], where=mask)
            np.copyto(self.last_busy, new["busy"], where=mask)
            period_cost = new["cost"].copy()
            delay = new["d"].copy()
        period = {
            "cost": period_cost,
            "event": self.event,
            "delivered": self.delivered,
            "attempts": self.attempts,
            "collisions": self.collisions,
            "delivery_slot": self.delivery_slot,
            "decision_delay": self.decision_delay,
            "delay": delay,
        }
        if mask is not None:
            period = {k: (v if k in ("cost", "delay") else v.copy()) for k, v in period.items()}
        return period
