"""Masked copies as bit operations: ``dst = where(mask, src, dst)`` without branches.

``np.copyto(dst, src, where=mask)`` and ``np.where`` cost about 10 ns per element on the
random masks of a network batch (a branch per element); the same selection done with the
masks widened to all-ones / all-zeros integers and ``xor``/``and`` on the arrays' bits runs at
memory speed and copies every bit exactly (NaN payloads included).
"""

from __future__ import annotations

import numpy as np

__all__ = ["Mask", "blend", "clear"]

_UINT = {1: np.uint8, 2: np.uint16, 4: np.uint32, 8: np.uint64}


class Mask:
    """A boolean mask with its bit-widened copies (built on first use per item size).

    Args:
        mask: ``(M, N)`` booleans.
    """

    def __init__(self, mask: np.ndarray) -> None:
        self.mask = np.ascontiguousarray(mask, dtype=bool)
        self._bits: dict[tuple[int, bool], np.ndarray] = {}

    def bits(self, itemsize: int, trailing: bool = False, invert: bool = False) -> np.ndarray:
        """All-ones where the mask is True (False with ``invert``), as unsigned ints of
        ``itemsize`` bytes; with ``trailing`` an extra axis of length 1 is added."""
        key = (itemsize, invert)
        out = self._bits.get(key)
        if out is None:
            u = _UINT[itemsize]
            m = ~self.mask if invert else self.mask
            out = self._bits[key] = np.negative(m.astype(u))
        return out[..., None] if trailing else out


_SCRATCH: dict[tuple[tuple[int, ...], int], np.ndarray] = {}


def _scratch(shape: tuple[int, ...], u: type) -> np.ndarray:
    """A reusable work array (one per shape and width; the engine is single-threaded)."""
    key = (shape, np.dtype(u).itemsize)
    out = _SCRATCH.get(key)
    if out is None:
        if len(_SCRATCH) > 64:
            _SCRATCH.clear()
        out = _SCRATCH[key] = np.empty(shape, dtype=u)
    return out


def blend(dst: np.ndarray, src: np.ndarray, mask: Mask) -> None:
    """``dst[mask] = src[mask]`` bit for bit (``src`` of ``dst``'s dtype, broadcastable)."""
    u = _UINT[dst.itemsize]
    d = dst.view(u)
    if not isinstance(src, np.ndarray) or src.dtype != dst.dtype:
        src = np.asarray(src, dtype=dst.dtype)
    tmp = np.bitwise_xor(d, src.view(u), out=_scratch(dst.shape, u))
    tmp &= mask.bits(dst.itemsize, trailing=dst.ndim > mask.mask.ndim)
    d ^= tmp


def clear(dst: np.ndarray, mask: Mask) -> None:
    """``dst[mask] = 0``."""
    u = _UINT[dst.itemsize]
    d = dst.view(u)
    d &= mask.bits(dst.itemsize, trailing=dst.ndim > mask.mask.ndim, invert=True)
