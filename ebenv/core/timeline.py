"""The asynchronous slot timeline: where each loop's ``R`` attempts fall in a frame of ``T`` slots.

Loop ``j`` samples at slot ``o_j`` of every frame; its stage ``r`` (0-based) takes slot
``(o_j + r) mod T``, of the same frame when ``o_j + r < T`` and of the next one otherwise
(the period *spills*). Everything here depends on the offsets only, so it is computed once per
reset; the engine's frame loop then works on whole ``(T, M, N)`` arrays instead of looping
over offsets.

When ``T >= 2R - 2`` every spilled period ends (slot ``<= R - 2``) before the first spilled
loop samples again (slot ``>= T - R + 1`` = :attr:`Timeline.phase2`): a frame then has two
decision points, its start (every loop that does not spill) and ``phase2`` (every loop that
spills), which is what lets the engine decide for all offsets in at most two calls.
"""

from __future__ import annotations

import numpy as np

from ebenv.core.blend import Mask

__all__ = ["Timeline"]


class Timeline:
    """Static per-slot masks of an asynchronous network.

    Args:
        offsets: ``(M, N)`` sampling offsets in ``[0, T)``.
        T: frame length; R: attempts per period; p_alpha: ``(R,)`` float32 per-stage
            transmission probabilities.

    Attributes:
        window: ``(T, M, N)`` slot ``s`` is one of the loop's ``R`` attempt slots.
        tail: ``(T, M, N)`` ... and it belongs to the period started in the previous frame.
        stage1: ``(T, M, N)`` uint8 stage ``1..R`` of slot ``s`` in the window, 0 outside.
        p: transmission probability per slot: a float32 scalar when all stages share it,
            else ``(T, M, N)`` float32.
        p_window: ``(T, M, N)`` float32 ``p`` inside the window, ``-1`` outside (a uniform in
            ``[0, 1)`` below it is a transmission: one comparison instead of two operations).
        stage_index: ``(R, M, N)`` flat index into a ``(T, M, N)`` array of the loop's stage
            ``r`` slot in the frame, ``(o + r) mod T``.
        head: ``(R, M, N)`` stage ``r`` of a spilled loop falls in the frame its period starts
            (``o + r < T``); its other stages fall in the next frame.
        period_index: ``(2, R, M, N)`` (built on first use, int32 when the record allows);
            ``period_index[c]`` is the flat index of the slot of stage ``r`` of the period that
            closes in a frame recorded in half ``c`` of a ``(2, T, M, N)`` two-frame record (the
            frame before in half ``1 - c``).
        period_cnt_index: ``(2, R, M, N)`` the same into a ``(2, T, N)`` record of slot counts.
        stage_weight: ``(R, 1, 1)`` uint8 ``1 .. R``.
        spilled: the loops whose attempts spill into the next frame (``o + R > T``).
        nonspilled: the others.
        any_spilled: some loop spills.
        since_end: ``(M, N)`` slots from the loop's sample to the end of the frame, ``T - o``.
        draw_slots: ``(T,)`` the slots in which some loop is in its window (random numbers are
            drawn for those only) once every spilled loop has a period in flight; ``n_draw``
            how many.
        phase2: the slot ``T - R + 1`` of the second decision point, or ``None`` when
            ``T < 2R - 2`` (then the engine steps slot by slot).
    """

    def __init__(self, offsets: np.ndarray, T: int, R: int, p_alpha: np.ndarray) -> None:
        self.T, self.R = T, R
        o = offsets[None]
        slot = np.arange(T)[:, None, None]
        stage = (slot - o) % T
        self.window = stage < R
        self.tail = self.window & (slot < o)
        self.stage1 = np.where(self.window, stage + 1, 0).astype(np.uint8)
        if np.all(p_alpha == p_alpha[0]):
            self.p: np.floating | np.ndarray = np.float32(p_alpha[0])
        else:
            self.p = p_alpha[np.minimum(stage, R - 1)]
        self.p_window = np.where(self.window, self.p, np.float32(-1)).astype(np.float32)
        M, N = offsets.shape
        stage_slot = (o + np.arange(R)[:, None, None]) % T
        self.stage_index = (stage_slot * (M * N) + np.arange(M * N).reshape(M, N)).astype(np.intp)
        spilled = offsets + R > T
        self.head = spilled[None] & (o + np.arange(R)[:, None, None] < T)
        self._stage_slot = stage_slot
        self._period: tuple[np.ndarray, np.ndarray] | None = None
        self.stage_weight = np.arange(1, R + 1, dtype=np.uint8)[:, None, None]
        self.spilled = Mask(spilled)
        self.nonspilled = Mask(~spilled)
        self.any_spilled = bool(spilled.any())
        self.n_spilled = int(spilled.sum())
        self.since_end = (T - offsets).astype(np.int64)
        self.draw_slots = self.window.any(axis=(1, 2))
        self.n_draw = int(np.count_nonzero(self.draw_slots))
        self.phase2: int | None = T - R + 1 if T >= 2 * R - 2 else None

    @property
    def period_index(self) -> np.ndarray:
        return self._period_indices()[0]

    @property
    def period_cnt_index(self) -> np.ndarray:
        return self._period_indices()[1]

    def _period_indices(self) -> tuple[np.ndarray, np.ndarray]:
        """``period_index`` and ``period_cnt_index`` (computed once, when first needed)."""
        if self._period is None:
            T, (M, N) = self.T, self.head.shape[1:]
            dtype = np.int32 if 2 * T * M * N < 2**31 else np.intp
            half = np.stack([self.head, ~self.head]).astype(dtype)  # half of stage r when the closing frame is in c
            row = half * T + self._stage_slot.astype(dtype)  # (2, R, M, N) slot in the two-frame record
            self._period = (
                row * (M * N) + np.arange(M * N, dtype=dtype).reshape(M, N),
                row * N + np.arange(N, dtype=dtype),
            )
        return self._period

    def frame_window(self, carry: np.ndarray, out: np.ndarray) -> np.ndarray:
        """The window of this frame when only the spilled loops in ``carry`` have a period in
        flight (after a reset none has): their tail slots stay, the others' go. Into ``out``."""
        np.greater(self.tail, carry[None], out=out)  # tail slots of loops without a period in flight
        np.logical_xor(self.window, out, out=out)
        return out
