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


_ONE = np.int64(1)

#: large batches: the scalar close runs on blocks of loops of about this many elements
_CHUNK = 1 << 14
_SCALAR_BUFFERS = ("keepf", "fullf", "full", "post", "tmp", "cost", "x", "eps", "s")

#: batches of ``_WHOLE_MIN`` to ``_WHOLE_CONSTANTS`` loops (``M N``) get whole-array constants and
#: float factors (see :meth:`Plant.bind`); below, numpy's per-call cost dominates either way
_WHOLE_MIN, _WHOLE_CONSTANTS = 1 << 8, 1 << 15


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
        growth: a bound on how much one close can grow the squared norms (see :meth:`_growth`).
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
        self._F_minus_1 = np.int64((self.F or 1) - 1)
        self.check_s = self.F is not None and self.F > 1  # otherwise s is eps or w
        self.scalar = n == 1 and m == 1
        self.has_q2 = bool(np.any(self.Q2 != 0))
        with np.errstate(over="ignore", invalid="ignore"):
            self.growth = self._growth()
        self.bind(1)

    def bind(self, N: int) -> None:
        """Prepare the scalar path's per-loop constants for batches of ``N`` networks: ``(M, 1)``
        columns, or (batches of a few hundred to 32768 loops) whole ``(M, N)`` arrays, with which
        numpy's elementwise loops run several times faster than with a broadcast column (same
        values, same bits)."""
        M = self.A.shape[0]
        whole = self.scalar and _WHOLE_MIN <= M * N <= _WHOLE_CONSTANTS
        self._N, self._whole = N, whole
        if not self.scalar:
            return

        def const(mats: np.ndarray) -> np.ndarray:
            col = np.ascontiguousarray(mats[:, :, 0])
            return np.ascontiguousarray(np.broadcast_to(col, (M, N))) if whole else col

        self._A, self._B, self._neg_L = const(self.A), const(self.B), const(-self.L)
        self._q1, self._q2, self._AF = const(self.Q1), const(self.Q2), const(self.AF)
        self._Wf = const(self.Wf)

    def _growth(self) -> float:
        """A factor ``g`` with ``|x'|^2, |eps'|^2, |s'|^2 <= g (|x|^2 + |eps|^2 + |s|^2 + |w|^2 +
        |w_old|^2)`` for one loop's close (:meth:`close`), whatever its outcome: ``4 c^2`` with
        ``c = max(|A| + |B| |L|, |A^F|, 1)`` (spectral norms, largest over the loops; each new
        vector is a sum of at most three terms ``c |.|``, and ``(p + q + r)^2 <= 3 (p^2 + q^2 + r^2)``;
        4 instead of 3 covers rounding). Infinite when a matrix is not finite."""
        mats = (self.A, self.B, self.L, self.AF)
        if not all(np.isfinite(m).all() for m in mats):
            return float("inf")
        c = max(_norm(self.A) + _norm(self.B) * _norm(self.L), _norm(self.AF), 1.0)
        return 4.0 * c * c if np.isfinite(c) else float("inf")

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
            if factor is self.Wf and out.shape[1] == self._N:  # the bound constant (same values)
                out[..., 0] *= self._Wf
            else:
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
        only_s: bool = False,
    ) -> None:
        """The closing of every loop's period, into ``buf`` (``x``, ``eps``, ``s``, ``d``,
        ``outcome``, ``cost``; work arrays ``keep``, ``post``, ``tmp``, ``full``, ``keepi``
        (int64 ``(M, N)``), and for scalar loops ``keepf``, ``fullf`` (float64 ``(M, N)``)).

        Args:
            x, eps, s: ``(M, N, n)`` state, prior estimation error, scheduler input.
            d: ``(M, N)`` delay ``d_{k-1}``. w: ``(M, N, n)`` the period's noise ``w_k``.
            w_old: ``w_{k-F}`` (used when ``F > 1``). delivered, event: ``(M, N)`` booleans.
            only_s: compute only the next scheduler input ``s`` (the same values, bit for bit,
                as the whole close's; the other outputs are left as they are).
        """
        b = buf
        keep = np.logical_not(delivered, out=b["keep"])
        if only_s and not self.scalar:
            self._scheduler_input(b, eps, s, d, w, w_old, keep)
            return
        if self.scalar:
            x0, e0, s0, w0 = x[..., 0], eps[..., 0], s[..., 0], w[..., 0]
            M, N = x0.shape
            rows = max(1, _CHUNK // N)
            if self._whole or rows >= M:
                self._close_scalar(b, x0, e0, s0, d, w0, w_old, keep, only_s=only_s)
            else:  # large batches: blocks of loops (rows) whose ~20 passes stay in cache
                for a in range(0, M, rows):
                    r = slice(a, a + rows)
                    self._close_scalar(
                        {k: b[k][r] for k in _SCALAR_BUFFERS},
                        x0[r],
                        e0[r],
                        s0[r],
                        d[r],
                        w0[r],
                        None if w_old is None else w_old[r],
                        keep[r],
                        r,
                        only_s,
                    )
            if only_s:
                return
        else:
            keep3 = keep[..., None]
            post = np.multiply(eps, keep3, out=b["post"])  # posterior estimation error xtilde_k
            u = -self.mat(self.L, x - post)
            b["x"][...] = self.mat(self.A, x) + self.mat(self.B, u) + w
            eps_next = b["eps"]
            eps_next[...] = self.mat(self.A, post) + w
            cost = b["cost"]
            cost[...] = self.quad(self.Q1, x)
            if self.has_q2:
                cost += self.quad(self.Q2, u)
            if self.F is None:
                b["s"][...] = eps_next
            else:
                self._scheduler_input(b, eps, s, d, w, w_old, keep)
        d_next = np.add(d, _ONE, out=b["d"])
        if self._whole:  # (small batches: a same-type product is faster than a cast one)
            np.copyto(b["keepi"], keep)
            d_next *= b["keepi"]
        else:
            d_next *= keep
        delivered8 = delivered.view(np.int8)
        outcome = np.add(delivered8, delivered8, out=b["outcome"])  # 2 delivered - event:
        outcome -= event.view(np.int8)  # 1 delivered, -1 event lost, 0 no event

    def _scheduler_input(
        self,
        b: dict[str, np.ndarray],
        eps: np.ndarray,
        s: np.ndarray,
        d: np.ndarray,
        w: np.ndarray,
        w_old: np.ndarray | None,
        keep: np.ndarray,
    ) -> None:
        """The next scheduler input ``s`` of :meth:`close` for loops of any dimension, into
        ``b["s"]`` (``F = None``: ``eps'``, computed here when ``b["eps"]`` may not hold it)."""
        F = self.F
        s_next = b["s"]
        if F is None:
            post = np.multiply(eps, keep[..., None], out=b["post"])
            s_next[...] = self.mat(self.A, post) + w
        elif F == 1:
            s_next[...] = w
        else:
            assert w_old is not None
            full = np.greater_equal(d, F - 1, out=b["full"])
            full &= keep
            tmp = b["tmp"]
            s_next[...] = self.mat(self.A, s)
            tmp[...] = self.mat(self.AF, w_old)
            tmp *= full[..., None]
            s_next -= tmp
            s_next *= keep[..., None]  # a delivery restarts the window: s_{k+1} = w_k
            s_next += w

    def _close_scalar(
        self,
        b: dict[str, np.ndarray],
        x: np.ndarray,
        eps: np.ndarray,
        s: np.ndarray,
        d: np.ndarray,
        w: np.ndarray,
        w_old: np.ndarray | None,
        keep: np.ndarray,
        rows: slice = slice(None),
        only_s: bool = False,
    ) -> None:
        """:meth:`close` of scalar loops on ``(M, N)`` arrays (elementwise, with the constants of
        :meth:`bind` and, for small batches, float 0/1 factors instead of booleans: the same
        products, bit for bit). The arrays may be the block ``rows`` of the loops (the constants'
        rows). With ``only_s`` only the next scheduler input (the same operations)."""
        if self._whole:  # small batches: same-type products (faster than casting a boolean)
            keepf = b["keepf"]
            np.copyto(keepf, keep)  # (not delivered) as 0.0 / 1.0
        else:  # large batches: the cast inside the product costs less than a pass over memory
            keepf = keep
        F = self.F
        if only_s:
            s_next = b["s"][..., 0]
            if F is None:  # eps' as below
                post = np.multiply(eps, keepf, out=b["post"][..., 0])
                np.multiply(self._A[rows], post, out=s_next)
                s_next += w
            elif F == 1:
                np.copyto(s_next, w)
            else:
                self._scheduler_scalar(b, s, d, w, w_old, keep, keepf, s_next, b["tmp"][..., 0], rows)
            return
        post = np.multiply(eps, keepf, out=b["post"][..., 0])  # posterior estimation error xtilde_k
        tmp = np.subtract(x, post, out=b["tmp"][..., 0])  # xhat_{k|k}
        tmp *= self._neg_L[rows]  # u_k
        cost = np.multiply(x, x, out=b["cost"])
        cost *= self._q1[rows]
        if self.has_q2:
            cost += self._q2[rows] * (tmp * tmp)
        x_next = np.multiply(self._B[rows], tmp, out=b["x"][..., 0])
        x_next += w
        np.multiply(self._A[rows], x, out=tmp)
        x_next += tmp
        eps_next = np.multiply(self._A[rows], post, out=b["eps"][..., 0])
        eps_next += w
        s_next = b["s"][..., 0]
        if F is None:
            np.copyto(s_next, eps_next)
        elif F == 1:
            np.copyto(s_next, w)
        else:
            self._scheduler_scalar(b, s, d, w, w_old, keep, keepf, s_next, tmp, rows)

    def _scheduler_scalar(
        self,
        b: dict[str, np.ndarray],
        s: np.ndarray,
        d: np.ndarray,
        w: np.ndarray,
        w_old: np.ndarray | None,
        keep: np.ndarray,
        keepf: np.ndarray,
        s_next: np.ndarray,
        tmp: np.ndarray,
        rows: slice,
    ) -> None:
        """The scheduler input of :meth:`_close_scalar` with memory ``F > 1``, into ``s_next``
        (``tmp``: a work array of its shape)."""
        assert w_old is not None
        full = np.greater_equal(d, self._F_minus_1, out=b["full"])  # the window is full
        full &= keep
        fullf = full
        if self._whole:
            fullf = b["fullf"]
            np.copyto(fullf, full)  # as 0.0 / 1.0
        np.multiply(self._A[rows], s, out=s_next)
        np.multiply(self._AF[rows], w_old[..., 0], out=tmp)
        tmp *= fullf
        s_next -= tmp
        s_next *= keepf  # a delivery restarts the window: s_{k+1} = w_k
        s_next += w
