"""What each loop did in each CSMA slot, for rendering: the slot codes and their recorder.

The engine records network 0 only, and only while :attr:`NetworkEngine.record_slots` is
True; the simulation never reads the record.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

__all__ = ["SlotCode", "SlotRecorder"]


class SlotCode(IntEnum):
    """What loop ``j`` did in one slot (the values stored in ``NetworkEngine.slot_codes``)."""

    #: no transmission by anyone else, none by the loop.
    IDLE = 0
    #: the loop did not transmit; another loop did (carrier sensed busy).
    SENSED_BUSY = 1
    #: the loop transmitted alone and the packet was delivered (ACK).
    DELIVERED = 2
    #: the loop transmitted together with another loop: collision.
    COLLIDED = 3
    #: the loop transmitted alone but the packet was lost (``p_loss``).
    LOST = 4


class SlotRecorder:
    """The ``(frame, M)`` slot codes of network 0 in the last frame.

    Args:
        frame: slots per frame (``R`` synchronous, ``T`` asynchronous).
        M: loops.
    """

    def __init__(self, frame: int, M: int) -> None:
        self.codes = np.zeros((frame, M), dtype=np.uint8)

    def clear(self) -> None:
        """Every slot idle (before a frame is recorded)."""
        self.codes.fill(SlotCode.IDLE)

    def record(
        self, slots: slice | int, att: np.ndarray, alone: np.ndarray, cnt: np.ndarray, multi: np.ndarray
    ) -> None:
        """Record network 0 of the slots ``slots``.

        Args:
            slots: which rows of :attr:`codes` (one slot or a range of them).
            att: ``(..., M)`` the loops' transmissions in those slots (network 0).
            alone: ``(..., M)`` delivered transmissions.
            cnt: ``(...,)`` transmitters per slot.
            multi: ``(...,)`` slots with a collision (``cnt >= 2``).
        """
        cnt = np.asarray(cnt)[..., None]
        code = np.where(cnt > att.view(np.uint8), np.uint8(SlotCode.SENSED_BUSY), np.uint8(SlotCode.IDLE))
        code[att] = SlotCode.LOST
        code[att & np.asarray(multi)[..., None]] = SlotCode.COLLIDED
        code[alone] = SlotCode.DELIVERED
        self.codes[slots] = code
