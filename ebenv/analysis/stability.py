"""Mean-square stability of one loop under its trigger, and the error sums it governs.

A loop's estimation error is reset to zero by a delivery and otherwise propagates through the
plant, ``eps' = A eps + w``. After the memory index has reached ``F`` it stays there until a
delivery, and the loop survives each further period undelivered with an asymptotic rate
``lambda_F`` (``1 - c g_F`` when the events at index ``F`` do not depend on the error's old
part: coin flips, or the window stage of a threshold on the memory-limited error with
``F = 1``; the spectral radius of the window operator for ``F >= 2``). The error's second
moment after ``n`` more periods grows like ``rho(A)^(2n)``, so the stationary moment, the
sum over the survival law, is finite iff

    rho(A)^2 * lambda_F < 1          (or the index F is never reached: S(F) = 0).

The derivation and the closed forms are in ``docs/analysis.md`` ("Stability and the ends of
the range"). :func:`geometric_moment_sum` is the Stein-equation sum that the coin-flip cost
and the Monte-Carlo model's tail need.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Stability", "geometric_moment_sum", "judge", "spectral_radius"]


@dataclass(frozen=True)
class Stability:
    """Verdict on one loop at one delivery probability.

    Attributes:
        stable: the stationary second moment of the estimation error is finite.
        growth: ``rho(A)^2 * lambda_F`` (``0`` when the index ``F`` is unreachable).
        rho_sq: ``rho(A)^2``.
        survival: ``lambda_F``, the per-period probability of staying undelivered at ``F``.
        reason: why the loop is unstable, ``None`` when it is stable.
    """

    stable: bool
    growth: float
    rho_sq: float
    survival: float
    reason: str | None = None


def spectral_radius(A: np.ndarray) -> float:
    """``rho(A) = max |eig(A)|`` (``|a|`` for a scalar plant, without an eigen-solver)."""
    A = np.asarray(A, dtype=np.float64)
    if A.size == 1:
        return abs(float(A.reshape(-1)[0]))
    return float(np.max(np.abs(np.linalg.eigvals(A))))


def judge(rho_sq: float, survival: float, *, reachable: bool = True, survival_label: str = "(1 - c g_F)") -> Stability:
    """The criterion ``rho(A)^2 * lambda_F < 1`` with a readable reason when it fails.

    Args:
        rho_sq: ``rho(A)^2``.
        survival: ``lambda_F`` in ``[0, 1]``.
        reachable: whether memory index ``F`` is ever reached (``S(F) > 0``); if not, the
            loop is delivered within ``F`` periods of every delivery and is always stable.
        survival_label: how ``lambda_F`` is written in the reason.
    """
    if not reachable:
        return Stability(True, 0.0, rho_sq, survival)
    growth = rho_sq * survival
    if growth < 1.0:
        return Stability(True, growth, rho_sq, survival)
    if survival >= 1.0:
        why = (
            f"never delivered once the memory index reaches F (lambda_F = 1) and rho(A)^2 = {rho_sq:.4g} >= 1: "
            "the error is an open-loop process that does not settle"
        )
    else:
        why = (
            f"rho(A)^2 {survival_label} = {rho_sq:.4g} * {survival:.7g} = {growth:.7g} >= 1: "
            "the error's second moment grows without bound"
        )
    return Stability(False, growth, rho_sq, survival, why)


def geometric_moment_sum(A: np.ndarray, V0: np.ndarray, W: np.ndarray, rate: float) -> np.ndarray:
    """``Y = (1 - q) sum_{n>=0} q^n V_n`` for ``V_{n+1} = A V_n A' + W``, ``q = 1 - rate``.

    The survival-weighted second moment of an error that starts at covariance ``V0`` and
    survives each period with probability ``q``, normalised by the mean survival time
    ``1 / rate``. It solves the Stein equation ``Y = q A Y A' + rate V0 + q W`` (finite iff
    ``q rho(A)^2 < 1``); ``rate = 0`` gives the open-loop stationary covariance
    ``Y = A Y A' + W`` (``rho(A) < 1``). Written in ``rate`` rather than ``q`` so that rare
    deliveries (``rate = 1e-9``) lose no digits.
    """
    q = 1.0 - rate
    rhs = rate * np.asarray(V0, dtype=np.float64) + q * np.asarray(W, dtype=np.float64)
    A = np.asarray(A, dtype=np.float64)
    if A.size == 1:
        a2 = float(A.reshape(-1)[0]) ** 2
        denom = (1.0 - a2) + rate * a2  # 1 - q a^2, without cancelling when rate is tiny
        return rhs / denom if denom > 0.0 else np.full_like(rhs, math.inf)
    return _stein_doubling(math.sqrt(q) * A, rhs)


def _stein_doubling(F: np.ndarray, Q: np.ndarray, max_doublings: int = 128) -> np.ndarray:
    """``X = sum_n F^n Q F'^n`` (``X = F X F' + Q``) by doubling: ``X <- X + F_k X F_k'``,
    ``F_k <- F_k^2``.

    Every term is positive semidefinite, so nothing cancels: accurate even when ``rho(F)`` is
    within ``1e-9`` of 1 (rare deliveries on a double integrator), where the Kronecker solve
    of ``scipy.linalg.solve_discrete_lyapunov`` is ill-conditioned (rcond ``1e-19``
    measured). ``log2`` of the series' length doublings; ``inf`` if it does not settle.
    """
    X = np.array(Q, dtype=np.float64)
    Fk = np.array(F, dtype=np.float64)
    for _ in range(max_doublings):
        X = X + Fk @ X @ Fk.T
        Fk = Fk @ Fk
        if not np.all(np.isfinite(X)):
            break
        if float(np.sum(Fk * Fk)) < 1e-40:
            return 0.5 * (X + X.T)
    return np.full_like(X, math.inf)
