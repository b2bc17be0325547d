"""The per-loop Markov chain of the event trigger and the CSMA with retransmissions.

One loop at sampling period ``k`` is in memory index ``m = min(d_{k-1}, F)``. From there

* an event happens with probability ``g[m]`` (the paper's ``p_gamma,m+1`` for ``m < F`` and
  ``p_gamma,f`` for ``m = F``), states ``(E, m, r)``; otherwise a non-event, ``(N, m)``;
* with an event the loop transmits in stage ``r = 1..R`` with probability ``p_alpha[r-1]``
  (state ``(T, m, r)``) until one stage succeeds: stage ``r`` succeeds with probability
  ``s_r = p_alpha[r-1] (1 - p_r) (1 - p_loss)``, where ``p_r`` is the busy (collision)
  probability of the stage under Bianchi's assumption;
* a delivery takes the loop to ``m = 0``, anything else to ``min(m + 1, F)``.

So the loop is delivered, given an event, with probability ``c = 1 - prod_r (1 - s_r)``,
independently of ``m``; it transmits in stage ``r``, given an event, with probability
``a_r = p_alpha[r-1] prod_{q<r} (1 - s_q)``. The stationary distribution of ``m`` follows from
flow balance (see ``docs/analysis.md``)::

    pi_m  = pi_{m-1} (1 - c g[m-1])                  m = 1 .. F-1
    pi_F  = pi_{F-1} (1 - c g[F-1]) / (c g[F])

Every function here broadcasts over leading axes (loops, batches of configurations): the event
probabilities have shape ``(..., F+1)``, per-stage quantities ``(..., R)``.
"""

from __future__ import annotations

import numpy as np

from ebenv.errors import InvalidInputError

__all__ = [
    "attempt_probs",
    "delay_pmf",
    "delivery_prob",
    "interdelivery_pmf",
    "mean_delay",
    "stationary",
    "survival",
]


def _as_probs(name: str, value: np.ndarray | float) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.size and (not np.all(np.isfinite(arr)) or arr.min() < 0.0 or arr.max() > 1.0):
        raise InvalidInputError(f"{name} must hold probabilities in [0, 1], got {arr.tolist()}")
    return arr


def attempt_probs(
    p_alpha: np.ndarray, busy: np.ndarray, p_loss: float | np.ndarray = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Per-stage transmission and success probabilities of one event.

    Args:
        p_alpha: persistence per stage, ``(..., R)``.
        busy: busy (collision) probability per stage, ``(..., R)``.
        p_loss: probability that a packet alone in its slot is lost.

    Returns:
        ``(a, s)``: ``a[..., r]`` is the probability that the event is transmitted in stage
        ``r`` (the loop is still contending and persists), ``s[..., r]`` the probability that
        it is delivered in stage ``r`` given that it is still contending there.
    """
    p_alpha = np.asarray(p_alpha, dtype=np.float64)
    busy = np.asarray(busy, dtype=np.float64)
    s = p_alpha * (1.0 - busy) * (1.0 - np.asarray(p_loss, dtype=np.float64)[..., None])
    still = np.cumprod(1.0 - s, axis=-1)
    before = np.concatenate([np.ones_like(still[..., :1]), still[..., :-1]], axis=-1)
    a = np.broadcast_to(p_alpha, before.shape) * before
    return a, np.broadcast_to(s, a.shape)


def delivery_prob(p_alpha: np.ndarray, busy: np.ndarray, p_loss: float | np.ndarray = 0.0) -> np.ndarray:
    """``c = P(delivery | event) = 1 - prod_r (1 - p_alpha_r (1 - p_r) (1 - p_loss))``, shape ``(...)``."""
    _, s = attempt_probs(p_alpha, busy, p_loss)
    return 1.0 - np.prod(1.0 - s, axis=-1)


def stationary(event_probs: np.ndarray, c: np.ndarray | float) -> np.ndarray:
    """Stationary distribution of the memory index ``m`` (``(..., F+1)``).

    Args:
        event_probs: ``g[..., m] = P(event | m)``, ``m = 0..F`` (length ``F+1 >= 1``).
        c: ``P(delivery | event)``, shape ``(...)``.

    A chain with ``c g[F] = 0`` that reaches ``F`` stays there: all its mass is at ``F``.
    """
    g = _as_probs("event_probs", event_probs)
    c = np.asarray(c, dtype=np.float64)
    shape = np.broadcast_shapes(g.shape[:-1], c.shape)
    g = np.broadcast_to(g, shape + g.shape[-1:])
    c = np.broadcast_to(c, shape)
    F = g.shape[-1] - 1
    if F == 0:
        return np.ones(shape + (1,))
    h = c[..., None] * g  # per-period delivery probability in each memory index
    u = np.ones(shape + (F + 1,))
    if F > 1:
        u[..., 1:F] = np.cumprod(1.0 - h[..., : F - 1], axis=-1)
    inflow = u[..., F - 1] * (1.0 - h[..., F - 1])  # flow from F-1 into F
    out = h[..., F]
    absorbed = (out <= 0.0) & (inflow > 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        u[..., F] = np.where(out > 0.0, inflow / np.where(out > 0.0, out, 1.0), 0.0)
    pi = u / u.sum(axis=-1, keepdims=True)
    if np.any(absorbed):
        pi = np.where(absorbed[..., None], np.eye(F + 1)[F], pi)
    return pi


def survival(event_probs: np.ndarray, c: np.ndarray | float, n: int) -> np.ndarray:
    """``S[..., z] = P(no delivery in z consecutive periods after a delivery)``, ``z = 0..n-1``.

    ``S[z] = prod_{j<z} (1 - c g[min(j, F)])``.
    """
    g = _as_probs("event_probs", event_probs)
    c = np.asarray(c, dtype=np.float64)
    F = g.shape[-1] - 1
    idx = np.minimum(np.arange(max(n - 1, 0)), F)
    h = c[..., None] * g[..., idx]
    S = np.cumprod(1.0 - h, axis=-1)
    return np.concatenate([np.ones(S.shape[:-1] + (1,)), S], axis=-1)[..., :n]


def delay_pmf(event_probs: np.ndarray, c: np.ndarray | float, n: int) -> np.ndarray:
    """Stationary ``P(d_k = z)``, ``z = 0..n-1``: the delay after period ``k``'s outcome.

    ``P(d_k = z) = p_delta S[z]`` (renewal: a delivery ``z`` periods ago, none since), so
    ``P(d_k = 0)`` is the reliability. The tail beyond ``n - 1`` is left out.
    """
    g = _as_probs("event_probs", event_probs)
    c = np.asarray(c, dtype=np.float64)
    pi = stationary(g, c)
    rel = c * np.sum(pi * g, axis=-1)
    return rel[..., None] * survival(g, c, n)


def interdelivery_pmf(event_probs: np.ndarray, c: np.ndarray | float, n: int) -> np.ndarray:
    """``P(tau = z)`` of the time between consecutive deliveries, ``z = 0..n-1`` (``P(0) = 0``).

    ``P(tau = z) = S[z-1] c g[min(z-1, F)]``. The paper's Corollary V.2 computes
    ``p_delta P(tau = z)``: the joint probability of a delivery at ``k`` whose previous delivery
    was ``z`` periods earlier (it sums to ``p_delta``, not to 1).
    """
    g = _as_probs("event_probs", event_probs)
    c = np.asarray(c, dtype=np.float64)
    F = g.shape[-1] - 1
    S = survival(g, c, max(n - 1, 1))
    idx = np.minimum(np.arange(S.shape[-1]), F)
    out = S * c[..., None] * g[..., idx]
    return np.concatenate([np.zeros(out.shape[:-1] + (1,)), out], axis=-1)[..., :n]


def mean_delay(event_probs: np.ndarray, c: np.ndarray | float) -> np.ndarray:
    """Stationary ``E[d_k]`` in closed form (``inf`` when the loop is never delivered).

    With ``S[F] = prod_{j<F} (1 - c g[j])`` and ``q = 1 - c g[F]``:
    ``E[d] = p_delta (sum_{z<F} z S[z] + S[F] (F / (1-q) + q / (1-q)^2))``.
    """
    g = _as_probs("event_probs", event_probs)
    c = np.asarray(c, dtype=np.float64)
    F = g.shape[-1] - 1
    pi = stationary(g, c)
    rel = c * np.sum(pi * g, axis=-1)
    S = survival(g, c, F + 1)
    z = np.arange(F)
    head = np.sum(z * S[..., :F], axis=-1)
    one_minus_q = c * g[..., F]
    with np.errstate(divide="ignore", invalid="ignore"):
        q = 1.0 - one_minus_q
        tail = S[..., F] * (F / one_minus_q + q / one_minus_q**2)
        tail = np.where(S[..., F] > 0.0, tail, 0.0)
        out = rel * (head + tail)
    return np.where(rel > 0.0, out, np.inf)
