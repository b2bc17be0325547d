"""The loops' plant, estimator and controller: matrices and the closing of a period.

Every loop's matrices are zero-padded to the largest state dimension ``n`` and input
dimension ``m`` and stacked loop-major, ``(M, a, b)``; states are ``(M, N, n)``. When period
``k`` closes (Section II of the paper):

* posterior estimation error ``xtilde_k = (1 - delta_k) eps_k``, estimate
  ``xhat_{k|k} = x_k - xtilde_k``, control ``u_k = -L xhat_{k|k}`` (LQR gain);
* stage cost ``x_k' Q1 x_k + u_k' Q2 u_k``;
* ``x_{k+1} = A x_k + B u_k + w_k``, ``eps_{k+1} = A xtilde_k + w_k``;
* scheduler input ``s_{k+1}``: ``eps_{k+1}`` (memory ``F = None``), ``w_k`` (``F = 1``), else
  ``(1 - delta_k)(A s_k - [d_{k-1} >= F - 1] A^F w_{k-F}) + w_k``;
* delay ``d_k = (1 - delta_k)(d_{k-1} + 1)``, outcome ``1`` delivered, ``-1`` event lost,
  ``0`` no event.

:meth:`Plant.close` computes all of it for every loop into preallocated buffers and changes
nothing else; the engine decides which loops commit it.
"""

from __future__ import annotations

import numpy as np

from ebenv.config import NetworkConfig
from ebenv.control import lqr, noise_factor

__all__ = ["Plant"]


def _norm(mats: np.ndarray) -> float:
    """Largest spectral norm of a stack of matrices."""
    return float(max(np.linalg.norm(m, 2) for m in mats)) if len(mats) else 0.0


def _pad(mats: list[np.ndarray], rows: int, cols: int) -> np.ndarray:
    out = np.zeros((len(mats), rows, cols))
    for j, mat in enumerate(mats):
        out[j, : mat.shape[0], : mat.shape[1]] = mat
    return out


class Plant:
    """The stacked matrices of a network's loops and the period-closing arithmetic.

    Args:
        config: the network (its loops and memory ``F``).

    Attributes:
        A, B, L, Wf, X0f, Q1, Q2: ``(M, ., .)`` padded matrices; ``L`` the LQR gains, ``Wf`` and
            ``X0f`` factors with ``Wf Wf' = W``, ``X0f X0f' = X0``.
        AF: ``A^F`` per loop (``A`` when ``F`` is None).
        scalar: every loop is scalar (``n = m = 1``): elementwise arithmetic.
        check_s: ``s`` can differ from ``eps`` and ``w`` (``F > 1``) and is checked for divergence.
    """

    def __init__(self, config: NetworkConfig) -> None:
        loops = config.loops
        n, m = config.n_max, config.m_max
        self.n, self.m, self.F = n, m, config.memory
        self.A = _pad([lp.A for lp in loops], n, n)
        self.B = _pad([lp.B for lp in loops], n, m)
        self.L = _pad([lqr(loop)[1] for loop in loops], m, n)
        self.Wf = _pad([noise_factor(lp.W) for lp in loops], n, n)
        self.X0f = _pad([noise_factor(lp.X0) for lp in loops], n, n)
        self.Q1 = _pad([lp.Q1 for lp in loops], n, n)
        self.Q2 = _pad([lp.Q2 for lp in loops], m, m)
        with np.errstate(over="ignore", invalid="ignore"):
            self.AF = np.stack([np.linalg.matrix_power(a, self.F or 1) for a in self.A])
        self.check_s = self.F is not None and self.F > 1  # otherwise s is eps or w
        self.scalar = n == 1 and m == 1
        self.has_q2 = bool(np.any(self.Q2 != 0))
        # the scalar path's constants, sliced once
        self._neg_L = -self.L
        self._q1 = self.Q1[:, :, 0]
        self._q2 = self.Q2[:, :, 0]

    def overflow_safe(self, bound: float) -> bool:
        """Whether one period from states with squared norms below ``bound`` stays far from
        floating-point overflow (else the engine computes under ``np.errstate(ignore)``)."""
        r = np.sqrt(bound)
        gain = _norm(self.L)
        noise = 20.0 * max(_norm(self.Wf), _norm(self.X0f)) * (1.0 + _norm(self.AF))
        state = r * (_norm(self.A) + 2.0 * _norm(self.B) * gain + 1.0) + noise
        cost = (_norm(self.Q1) + _norm(self.Q2) * 4.0 * gain * gain) * (state * state + r * r)
        return bool(np.isfinite(self.AF).all() and state < 1e100 and cost < 1e250)

    @staticmethod
    def mat(mats: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Apply one matrix per loop: ``mats (M, a, b)`` to ``v (M, N, b)`` -> ``(M, N, a)``."""
        if mats.shape[1] == 1 and mats.shape[2] == 1:
            return mats * v
        return np.matmul(v, mats.transpose(0, 2, 1))

    @staticmethod
    def quad(mats: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``v' Q v`` per loop and network: ``(M, N)``."""
        if mats.shape[1] == 1:
            return mats[:, :, 0] * (v[..., 0] * v[..., 0])
        return np.einsum("mni,mij,mnj->mn", v, mats, v)

    def gauss(self, rng: np.random.Generator, factor: np.ndarray, out: np.ndarray) -> np.ndarray:
        """``factor @ z`` per loop for standard normal ``z`` (``out.shape`` of them), into ``out``."""
        rng.standard_normal(out=out)
        if self.scalar:
            out *= factor
            return out
        out[...] = self.mat(factor, out)
        return out

    def close(
        self,
        buf: dict[str, np.ndarray],
        x: np.ndarray,
        eps: np.ndarray,
        s: np.ndarray,
        d: np.ndarray,
        w: np.ndarray,
        w_old: np.ndarray | None,
        delivered: np.ndarray,
        event: np.ndarray,
    ) -> None:
        """The closing of every loop's period, into ``buf`` (``x``, ``eps``, ``s``, ``d``,
        ``outcome``, ``cost``; work arrays ``keep``, ``post``, ``tmp``, ``full``).

        Args:
            x, eps, s: ``(M, N, n)`` state, prior estimation error, scheduler input.
            d: ``(M, N)`` delay ``d_{k-1}``. w: ``(M, N, n)`` the period's noise ``w_k``.
            w_old: ``w_{k-F}`` (used when ``F > 1``). delivered, event: ``(M, N)`` booleans.
        """
        b = buf
        keep = np.logical_not(delivered, out=b["keep"])
        keep3 = keep[..., None]
        post = np.multiply(eps, keep3, out=b["post"])  # posterior estimation error xtilde_k
        tmp = b["tmp"]
        if self.scalar:
            A, B = self.A, self.B
            np.subtract(x, post, out=tmp)  # xhat_{k|k}
            tmp *= self._neg_L  # u_k
            x0 = x[..., 0]
            cost = np.multiply(x0, x0, out=b["cost"])
            cost *= self._q1
            if self.has_q2:
                u0 = tmp[..., 0]
                cost += self._q2 * (u0 * u0)
            x_next = np.multiply(B, tmp, out=b["x"])
            x_next += w
            np.multiply(A, x, out=tmp)
            x_next += tmp
            eps_next = np.multiply(A, post, out=b["eps"])
            eps_next += w
        else:
            u = -self.mat(self.L, x - post)
            b["x"][...] = self.mat(self.A, x) + self.mat(self.B, u) + w
            eps_next = b["eps"]
            eps_next[...] = self.mat(self.A, post) + w
            cost = b["cost"]
            cost[...] = self.quad(self.Q1, x)
            if self.has_q2:
                cost += self.quad(self.Q2, u)
        F = self.F
        s_next = b["s"]
        if F is None:
            s_next[...] = eps_next
        elif F == 1:
            s_next[...] = w
        else:
            assert w_old is not None
            full = np.greater_equal(d, F - 1, out=b["full"])
            full &= keep
            if self.scalar:
                np.multiply(self.A, s, out=s_next)
                np.multiply(self.AF, w_old, out=tmp)
            else:
                s_next[...] = self.mat(self.A, s)
                tmp[...] = self.mat(self.AF, w_old)
            tmp *= full[..., None]
            s_next -= tmp
            s_next *= keep3  # a delivery restarts the window: s_{k+1} = w_k
            s_next += w
        d_next = np.add(d, 1, out=b["d"])
        d_next *= keep
        outcome = np.negative(event.view(np.int8), out=b["outcome"])  # -1 event, 0 none
        outcome += delivered.view(np.int8) * np.int8(2)  # delivered: -1 + 2 = 1
