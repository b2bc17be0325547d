"""Text and image renderings of the slot timeline (shared by every environment)."""

from __future__ import annotations

from collections import deque

import numpy as np

from ebenv.core.slots import SlotCode

__all__ = ["SlotLog", "ansi_line", "timeline_image"]

# slot codes recorded by the engine: what loop j did in a slot
IDLE, SENSED_BUSY, DELIVERED, COLLIDED, LOST = SlotCode  # the engine's slot codes, one enum
_COLOURS = np.array(
    [
        [245, 245, 245],  # idle
        [200, 200, 215],  # sensed another loop transmitting
        [40, 170, 70],  # delivered
        [215, 50, 45],  # collided
        [240, 150, 30],  # alone but lost
    ],
    dtype=np.uint8,
)


class SlotLog:
    """The last ``history`` frames of slot codes for one network: ``(frame, M)`` each."""

    def __init__(self, history: int = 32) -> None:
        self.frames: deque[np.ndarray] = deque(maxlen=history)

    def clear(self) -> None:
        self.frames.clear()

    def push(self, frame: np.ndarray) -> None:
        self.frames.append(np.array(frame, dtype=np.uint8))


def ansi_line(step: int, event: np.ndarray, delivered: np.ndarray, slot: np.ndarray, cost: np.ndarray) -> str:
    """One line per period: per loop ``.`` no event, ``x`` event lost, ``1..R`` delivered in slot r."""
    marks = "".join(
        (str(int(s)) if s < 10 else "+") if d else ("x" if e else ".") for e, d, s in zip(event, delivered, slot)
    )
    counts = f"delivered {int(np.sum(delivered))}/{int(np.sum(event))}"
    return f"k={step:6d} | {marks} | {counts} | mean cost {float(np.mean(cost)):.3f}"


def timeline_image(log: SlotLog, M: int, frame: int, history: int, cell: int = 8) -> np.ndarray:
    """An RGB image of the slot timeline: one row per loop, one column per slot, newest right."""
    width = history * frame
    codes = np.zeros((M, width), dtype=np.uint8)
    frames = list(log.frames)
    if frames:
        recent = np.concatenate([f.T for f in frames], axis=1)[:, -width:]
        codes[:, width - recent.shape[1] :] = recent
    img = _COLOURS[codes]
    img = np.repeat(np.repeat(img, cell, axis=0), cell, axis=1)
    # frame boundaries as thin dark lines
    for col in range(0, width, frame):
        img[:, col * cell] = (90, 90, 90)
    for row in range(1, M):
        img[row * cell, :] = (255, 255, 255)
    return np.ascontiguousarray(img)
