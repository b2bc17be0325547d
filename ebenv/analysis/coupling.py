"""Busy-channel probabilities from the other loops' transmission probabilities (Bianchi).

Under Bianchi's assumption a loop transmitting in a slot sees each other loop transmit in that
slot independently, with that loop's stationary per-slot transmission probability. The loops
are grouped in *classes* of identical, exchangeable loops (same chain, same sampling offset):
class ``a`` holds ``n_a`` loops and transmits in stage ``r`` with probability ``tx[a, r]``.

* synchronous: stage ``r`` of every loop shares slot ``r``::

      p[a, r] = 1 - (1 - tx[a, r])^(n_a - 1) prod_{b != a} (1 - tx[b, r])^(n_b)

* asynchronous, given offsets ``o``: stage ``r`` of loop ``j`` is in frame slot
  ``(o_j + r - 1) mod T``; since ``T >= R`` at most one stage of each other loop falls in it;
* asynchronous, averaged over offsets drawn uniformly and independently: every stage of every
  other loop falls in the slot with probability ``1/T``, mutually exclusively, so a loop ``i``
  occupies the slot with probability ``(1/T) sum_r tx[i, r]``, the same for all stages.

All functions broadcast over leading batch axes: ``tx`` is ``(..., K, R)``, ``counts`` ``(K,)``
or ``(..., K)``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["busy_async_average", "busy_async_offsets", "busy_synchronous", "product_excluding_self"]


def product_excluding_self(free: np.ndarray, counts: np.ndarray, axis: int = -2) -> np.ndarray:
    """``prod_b free_b^(n_b - [b == a])`` for every class ``a`` along ``axis``.

    Computed with prefix and suffix products, so it stays exact when some ``free_b`` is 0.
    """
    free = np.moveaxis(np.asarray(free, dtype=np.float64), axis, -1)
    counts = np.asarray(counts, dtype=np.float64)
    counts = np.moveaxis(np.broadcast_to(counts, np.moveaxis(free, -1, axis).shape), axis, -1)
    with np.errstate(invalid="ignore"):
        powered = np.where(counts > 0, free**counts, 1.0)
        self_part = np.where(counts > 1, free ** np.maximum(counts - 1, 0), 1.0)
    ones = np.ones(powered.shape[:-1] + (1,))
    prefix = np.concatenate([ones, np.cumprod(powered, axis=-1)[..., :-1]], axis=-1)
    suffix = np.concatenate([np.cumprod(powered[..., ::-1], axis=-1)[..., -2::-1], ones], axis=-1)
    out = prefix * suffix * self_part
    return np.moveaxis(out, -1, axis)


def busy_synchronous(tx: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Busy probability per class and stage in a synchronous network, ``(..., K, R)``."""
    tx = np.asarray(tx, dtype=np.float64)
    counts = np.asarray(counts, dtype=np.float64)[..., None]
    return 1.0 - product_excluding_self(1.0 - tx, counts, axis=-2)


def busy_async_average(tx: np.ndarray, counts: np.ndarray, T: int) -> np.ndarray:
    """Busy probability averaged over uniform independent offsets, ``(..., K, R)`` (equal over r)."""
    tx = np.asarray(tx, dtype=np.float64)
    load = np.sum(tx, axis=-1) / float(T)
    p = 1.0 - product_excluding_self(1.0 - load, np.asarray(counts, dtype=np.float64), axis=-1)
    return np.broadcast_to(p[..., None], tx.shape).copy()


def slot_load(tx: np.ndarray, offsets: np.ndarray, T: int) -> np.ndarray:
    """``load[..., a, t]``: probability that a loop of class ``a`` transmits in frame slot ``t``."""
    tx = np.asarray(tx, dtype=np.float64)
    offsets = np.asarray(offsets, dtype=np.int64)
    R = tx.shape[-1]
    stage = (np.arange(T) - offsets[..., None]) % T  # stage index (0-based) occupying slot t
    padded = np.concatenate([tx, np.zeros(tx.shape[:-1] + (1,))], axis=-1)
    idx = np.where(stage < R, stage, R)
    idx = np.broadcast_to(idx, tx.shape[:-1] + (T,))
    return np.take_along_axis(padded, idx, axis=-1)


def busy_async_offsets(tx: np.ndarray, counts: np.ndarray, offsets: np.ndarray, T: int) -> np.ndarray:
    """Busy probability per class and stage for given sampling offsets, ``(..., K, R)``.

    Stage ``r`` of class ``a`` is in slot ``s = (o_a + r) mod T``; class ``b`` occupies it
    with its stage ``(s - o_b) mod T`` when that is below ``R`` (at most one, since ``T >= R``).
    Only the ``K x R x K`` (class, stage, other class) pairs are formed, never the frame's
    ``T`` slots, so the cost does not grow with ``T``.

    Args:
        tx: per-class, per-stage transmission probabilities ``(..., K, R)``.
        counts: loops per class.
        offsets: the sampling offset of each class, ``(..., K)``, in ``[0, T)``.
        T: slots per frame (``T >= R``).
    """
    tx = np.asarray(tx, dtype=np.float64)
    K, R = tx.shape[-2:]
    offsets = np.broadcast_to(np.asarray(offsets, dtype=np.int64), tx.shape[:-1])
    counts = np.broadcast_to(np.asarray(counts, dtype=np.float64), tx.shape[:-1])
    slot = (offsets[..., :, None] + np.arange(R)) % T  # (..., K_a, R)
    stage = (slot[..., None] - offsets[..., None, None, :]) % T  # (..., K_a, R, K_b)
    padded = np.concatenate([tx, np.zeros(tx.shape[:-1] + (1,))], axis=-1)  # (..., K_b, R + 1)
    idx = np.where(stage < R, stage, R)
    # load[..., a, r, b] = padded[..., b, idx[..., a, r, b]]
    flat = np.moveaxis(idx, -1, -3).reshape(idx.shape[:-3] + (K, K * R))  # (..., K_b, K_a * R)
    load = np.take_along_axis(padded, flat, axis=-1).reshape(idx.shape[:-3] + (K, K, R))  # (..., b, a, r)
    load = np.moveaxis(load, -3, -1)  # (..., K_a, R, K_b)
    expo = counts[..., None, None, :] - np.eye(K)[:, None, :]  # the other loops: n_b - [b == a]
    with np.errstate(invalid="ignore"):
        powered = np.where(expo > 0, (1.0 - load) ** np.maximum(expo, 0.0), 1.0)
    return 1.0 - np.prod(powered, axis=-1)
