"""LQR gains from the discrete-time algebraic Riccati equation, and noise square roots.

The controller of every loop is ``u_k = -L xhat_{k|k}`` (the paper's ``Eq:Controller``) with
the infinite-horizon LQR gain ``L = (B'PB + Q2)^-1 B'PA``, where ``P`` solves the DARE
``P = Q1 + A'PA - A'PB (B'PB + Q2)^-1 B'PA``. ``Q2 = 0`` is allowed as long as ``B'PB`` is
invertible (the paper's scalar plants give the deadbeat gain ``L = A / B``).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import scipy.linalg

from ebenv.config import LoopConfig
from ebenv.errors import InvalidInputError

__all__ = ["lqr", "noise_factor"]


def _riccati_iteration(A: np.ndarray, B: np.ndarray, Q1: np.ndarray, Q2: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore", invalid="ignore"):  # a diverging iteration is reported below
        return _riccati_loop(A, B, Q1, Q2)


def _riccati_loop(A: np.ndarray, B: np.ndarray, Q1: np.ndarray, Q2: np.ndarray) -> np.ndarray:
    P = Q1.copy()
    for _ in range(100_000):
        S = B.T @ P @ B + Q2
        K = np.linalg.solve(S, B.T @ P @ A)
        P_next = Q1 + A.T @ P @ A - A.T @ P @ B @ K
        P_next = 0.5 * (P_next + P_next.T)
        if np.allclose(P_next, P, rtol=1e-13, atol=1e-13):
            return P_next
        if not np.all(np.isfinite(P_next)):
            break
        P = P_next
    raise np.linalg.LinAlgError("Riccati iteration did not converge")


@lru_cache(maxsize=256)
def _lqr_cached(loop: LoopConfig) -> tuple[np.ndarray, np.ndarray]:
    A, B, Q1, Q2 = loop.A, loop.B, loop.Q1, loop.Q2
    try:
        P = scipy.linalg.solve_discrete_are(A, B, Q1, Q2)
    except (np.linalg.LinAlgError, ValueError):
        try:
            P = _riccati_iteration(A, B, Q1, Q2)
        except np.linalg.LinAlgError:
            raise InvalidInputError(
                "LoopConfig: the Riccati equation has no stabilizing solution for these A, B, Q1, Q2 "
                "((A, B) must be stabilizable and B'PB + Q2 invertible)"
            ) from None
    S = B.T @ P @ B + Q2
    try:
        L = np.linalg.solve(S, B.T @ P @ A)
    except np.linalg.LinAlgError:
        raise InvalidInputError("LoopConfig: B'PB + Q2 is singular; make Q2 positive definite") from None
    if not (np.all(np.isfinite(L)) and np.all(np.isfinite(P))):
        raise InvalidInputError("LoopConfig: the LQR gain is not finite for these A, B, Q1, Q2")
    P.setflags(write=False)
    L.setflags(write=False)
    return P, L


def lqr(loop: LoopConfig) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(P, L)``: the DARE solution (``n x n``) and the LQR gain (``m x n``)."""
    return _lqr_cached(loop)


def noise_factor(cov: np.ndarray) -> np.ndarray:
    """A matrix ``S`` with ``S S' = cov`` for a symmetric PSD ``cov`` (singular allowed)."""
    eigval, eigvec = np.linalg.eigh(cov)
    return eigvec * np.sqrt(np.clip(eigval, 0.0, None))
