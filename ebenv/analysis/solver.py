"""Restarted GMRES for batches of small nonsymmetric systems (Givens rotations, no shared state).

The grid event model (:mod:`~ebenv.analysis.events.grid`) solves one linear system per
delivery probability for the window stage's masses and moments: ``N = n**2`` unknowns
(``12544`` at the default grid of ``F = 3``) behind a matrix-free operator. scipy's
``gmres`` spends most of such a solve in Python bookkeeping; :func:`gmres` keeps the
arithmetic in BLAS-2 products and the small least-squares problems in scalar Python.

Thread safety: the Krylov basis lives in a per-thread scratch buffer (reused between calls
of one thread: a fresh array of a few MB costs its page faults at every solve); everything
else is local to the call. Threads solving different systems concurrently get what they
would get one after the other, provided their operators ``mv`` share no mutable state.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable

import numpy as np

__all__ = ["gmres"]

_local = threading.local()


def _workspace(shape: tuple[int, ...]) -> np.ndarray:
    """This thread's scratch array of ``shape`` (grown on demand, kept between calls)."""
    buf = getattr(_local, "buf", None)
    size = math.prod(shape)
    if buf is None or buf.size < size:
        buf = _local.buf = np.empty(size)
    return buf[:size].reshape(shape)


def gmres(
    mv: Callable[[np.ndarray], np.ndarray],
    rhs: np.ndarray,
    rtol: float = 1e-11,
    restart: int = 30,
    max_restarts: int = 40,
    x0: np.ndarray | None = None,
) -> np.ndarray:
    """Restarted GMRES for a batch of systems ``mv(x) = rhs`` (``rhs`` is ``(nc, N)``).

    ``mv`` maps a ``(nc, N)`` batch to ``(nc, N)``; every system runs the same iterations
    and has its own Krylov basis and least-squares problem. The basis is orthogonalised by
    classical Gram-Schmidt applied twice (two BLAS-2 products per pass instead of ``2k``
    vector operations; one pass loses orthogonality here) and the small least-squares
    problems are updated by Givens rotations in scalar arithmetic, so an iteration costs one
    ``mv`` and four matrix-vector products with the basis.

    Args:
        mv: the operator, applied to a ``(nc, N)`` batch (a view of the basis: read it, do not
            keep it or write into it).
        rhs: right-hand sides ``(nc, N)``; an all-zero batch returns zeros (or ``x0``).
        rtol: relative residual ``|rhs - mv(x)| <= rtol |rhs|`` per system.
        restart: Krylov dimension before a restart.
        max_restarts: restart budget; the last iterate is returned when it is spent.
        x0: starting guess ``(nc, N)`` (zeros when ``None``).

    Returns:
        The solutions, ``(nc, N)``.
    """
    nc, N = rhs.shape
    x = np.zeros_like(rhs) if x0 is None else np.array(x0, dtype=np.float64).reshape(rhs.shape)
    bnorm = np.sqrt(np.einsum("ij,ij->i", rhs, rhs)).tolist()
    if all(b == 0.0 for b in bnorm):
        return x
    tol = [rtol * b for b in bnorm]
    start_zero = x0 is None
    for _ in range(max_restarts):
        r = rhs.copy() if start_zero else rhs - mv(x)
        start_zero = False
        beta = np.sqrt(np.einsum("ij,ij->i", r, r)).tolist()
        active = [beta[i] > tol[i] for i in range(nc)]
        if not any(active):
            return x
        V = _workspace((nc, restart + 1, N))
        for i in range(nc):
            np.multiply(r[i], 1.0 / beta[i] if beta[i] > 0 else 1.0, out=V[i, 0])
        Rm = [[[0.0] * restart for _ in range(restart + 1)] for _ in range(nc)]  # rotated Hessenberg
        cs = [[0.0] * restart for _ in range(nc)]
        sn = [[0.0] * restart for _ in range(nc)]
        g = [[beta[i]] + [0.0] * restart for i in range(nc)]
        kk = restart
        for k in range(restart):
            w = mv(V[:, k])
            done = True
            for i in range(nc):
                Vk, wi = V[i, : k + 1], w[i]
                h = Vk @ wi
                wi -= h @ Vk
                h2 = Vk @ wi  # second pass: orthogonal to rounding
                wi -= h2 @ Vk
                h += h2
                hn = math.sqrt(float(wi @ wi))
                np.multiply(wi, 1.0 / hn if hn > 1e-300 else 1.0, out=V[i, k + 1])
                col = h.tolist() + [hn]
                ci, si = cs[i], sn[i]
                for j in range(k):
                    t = ci[j] * col[j] + si[j] * col[j + 1]
                    col[j + 1] = -si[j] * col[j] + ci[j] * col[j + 1]
                    col[j] = t
                d = math.hypot(col[k], col[k + 1])
                ck, sk = (col[k] / d, col[k + 1] / d) if d > 0.0 else (1.0, 0.0)
                ci[k], si[k] = ck, sk
                col[k] = d
                Ri = Rm[i]
                for j in range(k + 1):
                    Ri[j][k] = col[j]
                gi = g[i]
                gi[k + 1] = -sk * gi[k]
                gi[k] = ck * gi[k]
                done = done and (abs(gi[k + 1]) <= tol[i] or hn <= 1e-14 * bnorm[i])
            if done:
                kk = k + 1
                break
        for i in range(nc):
            if not active[i]:
                continue
            # back substitution R y = g on the kk x kk upper triangle
            y = [0.0] * kk
            Ri, gi = Rm[i], g[i]
            for j in range(kk - 1, -1, -1):
                s = gi[j] - sum(Ri[j][q] * y[q] for q in range(j + 1, kk))
                y[j] = s / Ri[j][j] if Ri[j][j] != 0.0 else 0.0
            x[i] += np.asarray(y) @ V[i, :kk]
    return x
