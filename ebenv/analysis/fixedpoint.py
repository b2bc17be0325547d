"""A vectorised, safeguarded fixed-point solver ``x = G(x)`` for a batch of problems.

Each problem of the batch is a vector in the box ``[lo, hi]``. The solver runs Anderson-
accelerated iterations (a step is kept only if it lowers the residual, else a damped Picard
step with a halving damping factor is taken) on all unconverged problems at once; problems
that still have not converged fall back to :func:`scipy.optimize.root` (``hybr``, then
``lm``). It reports iterations and residual per problem and raises :class:`RuntimeError` when
a problem cannot be solved.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.optimize

from ebenv.errors import InvalidInputError

__all__ = ["FixedPointResult", "check_solver_settings", "solve_fixed_point"]

#: ``G(x, rows)``: the map evaluated on the rows ``rows`` of the batch; ``x`` is ``(len(rows), n)``.
BatchMap = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass
class FixedPointResult:
    """Solution of a batch of fixed-point problems.

    Attributes:
        x: the fixed points, ``(B, n)``.
        iterations: map evaluations used per problem, ``(B,)``.
        residual: ``max |G(x) - x|`` at the solution, per problem, ``(B,)``.
        converged: per problem, ``(B,)``.
        method: per problem, ``"anderson"`` or ``"root"``.
    """

    x: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray
    converged: np.ndarray
    method: list[str]


def check_solver_settings(tol: Any, max_iter: Any) -> tuple[float, int]:
    """Validate the user-facing solver settings: ``tol`` a finite float ``> 0``, ``max_iter`` an
    integer ``>= 1`` (booleans are neither). Returns them as ``(float, int)``.

    Raises:
        ValueError: naming the parameter, the allowed range and the value given.
    """
    if isinstance(tol, bool) or not isinstance(tol, int | float | np.integer | np.floating):
        raise InvalidInputError(f"tol must be a finite number > 0, got {tol!r}")
    if not math.isfinite(float(tol)) or float(tol) <= 0.0:
        raise InvalidInputError(f"tol must be a finite number > 0, got {tol!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, int | np.integer):
        raise InvalidInputError(f"max_iter must be an integer >= 1, got {max_iter!r}")
    if int(max_iter) < 1:
        raise InvalidInputError(f"max_iter must be an integer >= 1, got {max_iter!r}")
    return float(tol), int(max_iter)


def _anderson_step(X: np.ndarray, Gx: np.ndarray) -> np.ndarray:
    """Anderson (type II) extrapolation from histories ``X``, ``Gx`` of shape ``(h, n)``."""
    F = Gx - X
    dF = np.diff(F, axis=0)
    dG = np.diff(Gx, axis=0)
    gamma, *_ = np.linalg.lstsq(dF.T, F[-1], rcond=None)
    return Gx[-1] - gamma @ dG


def solve_fixed_point(
    fn: BatchMap,
    x0: np.ndarray,
    *,
    lo: float = 0.0,
    hi: float = 1.0,
    tol: float = 1e-12,
    max_iter: int = 300,
    history: int = 5,
    raise_on_failure: bool = True,
) -> FixedPointResult:
    """Solve ``x = fn(x)`` for every row of ``x0`` (``(B, n)``), keeping ``x`` in ``[lo, hi]``.

    ``max_iter`` (an integer ``>= 0``) bounds the accelerated iterations before the
    root-finding fallback. ``tol`` is used as given (a negative one never converges, which
    the tests use to exercise the failure path); user-facing callers validate it with
    :func:`check_solver_settings`. A problem above ``tol`` at the end raises
    :class:`RuntimeError` if ``raise_on_failure``, else is reported with ``converged = False``.
    """
    if isinstance(max_iter, bool) or not isinstance(max_iter, int | np.integer) or max_iter < 0:
        raise InvalidInputError(f"max_iter must be an integer >= 0, got {max_iter!r}")
    if isinstance(tol, bool) or not isinstance(tol, int | float | np.integer | np.floating) or math.isnan(tol):
        raise InvalidInputError(f"tol must be a number, got {tol!r}")
    x = np.clip(np.array(x0, dtype=np.float64), lo, hi)
    if x.ndim != 2:
        raise InvalidInputError(f"x0 must be (batch, n), got shape {x.shape}")
    B, n = x.shape
    iterations = np.zeros(B, dtype=np.int64)
    residual = np.full(B, np.inf)
    converged = np.zeros(B, dtype=bool)
    method = ["anderson"] * B
    damping = np.ones(B)
    hist_x: list[list[np.ndarray]] = [[] for _ in range(B)]
    hist_g: list[list[np.ndarray]] = [[] for _ in range(B)]
    all_rows = np.arange(B)
    gx = fn(x, all_rows)
    iterations += 1
    res = np.max(np.abs(gx - x), axis=1) if n else np.zeros(B)
    residual[:] = res
    converged = res <= tol
    for _ in range(max_iter):
        active = np.flatnonzero(~converged)
        if active.size == 0:
            break
        proposals = np.empty((active.size, n))
        for k, b in enumerate(active):
            hist_x[b].append(x[b].copy())
            hist_g[b].append(gx[b].copy())
            if len(hist_x[b]) > history + 1:
                hist_x[b].pop(0)
                hist_g[b].pop(0)
            if len(hist_x[b]) >= 2 and damping[b] == 1.0:
                try:
                    prop = _anderson_step(np.array(hist_x[b]), np.array(hist_g[b]))
                except np.linalg.LinAlgError:
                    prop = gx[b]
            else:
                prop = x[b] + damping[b] * (gx[b] - x[b])
            if not np.all(np.isfinite(prop)):
                prop = x[b] + damping[b] * (gx[b] - x[b])
            proposals[k] = np.clip(prop, lo, hi)
        g_new = fn(proposals, active)
        iterations[active] += 1
        res_new = np.max(np.abs(g_new - proposals), axis=1) if n else np.zeros(active.size)
        better = res_new < residual[active]
        for k, b in enumerate(active):
            if better[k] or not np.isfinite(residual[b]):
                x[b] = proposals[k]
                gx[b] = g_new[k]
                residual[b] = res_new[k]
                damping[b] = min(1.0, damping[b] * 2.0)
            else:
                # reject: restart the history and damp the Picard step
                damping[b] = max(damping[b] * 0.5, 1.0 / 1024)
                hist_x[b].clear()
                hist_g[b].clear()
        converged = residual <= tol
    for b in np.flatnonzero(~converged):
        row = np.array([b])

        def resid(y: np.ndarray, row: np.ndarray = row) -> np.ndarray:
            y = np.clip(y, lo, hi)
            return fn(y[None, :], row)[0] - y

        best_x, best_r = x[b].copy(), residual[b]
        for meth in ("hybr", "lm"):
            try:
                sol = scipy.optimize.root(resid, best_x, method=meth, tol=tol * 1e-2)
            except (ValueError, np.linalg.LinAlgError):
                continue
            iterations[b] += int(getattr(sol, "nfev", 0))
            cand = np.clip(sol.x, lo, hi)
            r = float(np.max(np.abs(resid(cand)))) if n else 0.0
            if r < best_r:
                best_x, best_r = cand, r
            if best_r <= tol:
                break
        x[b] = best_x
        residual[b] = best_r
        method[b] = "root"
        converged[b] = best_r <= tol
    if raise_on_failure and not np.all(converged):
        bad = np.flatnonzero(~converged)
        raise RuntimeError(
            f"busy-channel fixed point did not converge for {bad.size} of {B} problem(s) "
            f"(worst residual {np.max(residual[bad]):.3g} > tolerance {tol:.1g}); "
            "try a larger max_iter or a looser tol"
        )
    return FixedPointResult(x=x, iterations=iterations, residual=residual, converged=converged, method=method)
