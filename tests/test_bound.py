"""The average-rate lower bound (``ebenv.analysis.lower_bound``): exact per-loop values against
independent computations, the limits, and below every simulated policy."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import scipy.integrate
import scipy.optimize
import scipy.special
import scipy.stats

import ebenv
from ebenv.analysis import BoundResult, lower_bound
from ebenv.analysis.pricedloop import actions, one_period_value, quadform_moments, scalar_value
from ebenv.config import ChannelConfig, LoopConfig, NetworkConfig
from ebenv.control import lqr
from ebenv.errors import InvalidInputError
from ebenv.outputs import dumps_json
from ebenv.triggers import Always, CentralizedScheduler, ErrorThreshold, Threshold


def _phi(x):
    return np.exp(-0.5 * x * x) / math.sqrt(2 * math.pi)


def _renewal_threshold(a: float, tau: float, mu: float, n: int = 80) -> float:
    """Average cost of "transmit when |z| > tau" without losses, as a renewal-reward ratio: a cycle
    starts from a fresh noise and ends with the delivery (Nystrom on [-tau, tau], no symmetry used)."""
    x, w = np.polynomial.legendre.leggauss(n)
    y, wy = tau * x, tau * w
    K = wy[None, :] * _phi(y[None, :] - a * y[:, None])
    V = np.linalg.solve(np.eye(n) - K, y * y)  # error cost until the delivery
    T = np.linalg.solve(np.eye(n) - K, np.ones(n))  # periods until the delivery
    start = wy * _phi(y)
    return float((start @ V + mu) / (start @ T + 1.0))


def _value_iteration(a: float, loss: float, R: int, mu: float, Z: float = 12.0, dz: float = 0.02) -> float:
    """Relative value iteration on cells of the whole line with exact Gaussian cell probabilities
    (an independent, O(dz^2)-accurate solution of the priced problem)."""
    edges = np.arange(-Z, Z + dz / 2, dz)
    c = 0.5 * (edges[1:] + edges[:-1])
    m = a * c
    P = scipy.special.ndtr(edges[None, 1:] - m[:, None]) - scipy.special.ndtr(edges[None, :-1] - m[:, None])
    P[:, 0] += scipy.special.ndtr(edges[0] - m)
    P[:, -1] += 1 - scipy.special.ndtr(edges[-1] - m)
    p0 = scipy.special.ndtr(edges[1:]) - scipy.special.ndtr(edges[:-1])
    p0[0] += scipy.special.ndtr(edges[0])
    p0[-1] += 1 - scipy.special.ndtr(edges[-1])
    _, s, n = actions(loss, R)
    z2 = c * c + dz * dz / 12
    h = np.zeros(c.size)
    mid = c.size // 2
    g = 0.0
    for _ in range(3000):
        Q = s[None, :] * (z2 + P @ h)[:, None] + mu * n[None, :] + (1 - s[None, :]) * (p0 @ h)
        hn = Q.min(axis=1)
        g = hn[mid]
        hn -= g
        if np.max(np.abs(hn - h)) < 1e-11:
            break
        h = hn
    return float(g)


def _network(loops, R, loss=0.0, T=None, memory=None):
    return NetworkConfig(tuple(loops), ChannelConfig(R=R, p_alpha=0.3, p_loss=loss, T=T), memory=memory)


def _always_cost(loop: LoopConfig, loss: float, k: int) -> float:
    """A scalar loop that makes up to k attempts every period: ``tr(PW) + G s W / (1 - s A^2)``, ``s = loss^k``."""
    P, L = lqr(loop)
    G = float((L.T @ (loop.B.T @ P @ loop.B + loop.Q2) @ L)[0, 0])
    s = loss**k
    return float(P[0, 0] * loop.W[0, 0]) + G * s * float(loop.W[0, 0]) / (1 - s * float(loop.A[0, 0]) ** 2)


# --------------------------------------------------------------------------- the per-loop problem


@pytest.mark.parametrize("a", [0.0, 0.5, 1.0, 1.1, -0.9])
@pytest.mark.parametrize("mu", [0.1, 1.0, 5.0])
def test_scalar_value_is_the_best_threshold_without_losses(a, mu):
    v, _ = scalar_value(a, 0.0, 3, mu)
    best = scipy.optimize.minimize_scalar(
        lambda t: _renewal_threshold(a, t, mu), bounds=(1e-3, 12), method="bounded", options={"xatol": 1e-10}
    )
    assert v.value == pytest.approx(best.fun, rel=1e-10, abs=1e-12)
    assert v.breakpoints[0] == pytest.approx(best.x, rel=1e-6) and v.attempts == (0, 1)
    assert v.cost + mu * v.rate == pytest.approx(v.value, rel=1e-12)


@pytest.mark.parametrize(
    ("a", "loss", "R", "mu"),
    [(1.0, 0.2, 3, 1.0), (1.1, 0.3, 5, 2.0), (0.5, 0.1, 2, 0.5), (0.95, 0.5, 2, 3.0)],
)
def test_scalar_value_with_losses_matches_value_iteration(a, loss, R, mu):
    v, _ = scalar_value(a, loss, R, mu)
    assert v.value == pytest.approx(_value_iteration(a, loss, R, mu), rel=2e-4)
    # retrying after a loss is worth it exactly when the first attempt is: all R attempts or none
    assert v.attempts == (0, R)


@pytest.mark.parametrize(("loss", "R"), [(0.0, 1), (0.0, 4), (0.2, 3)])
@pytest.mark.parametrize("mu", [0.3, 2.0])
def test_a_zero_is_the_one_period_problem_in_closed_form(loss, R, mu):
    # errors are fresh noises every period: min_k E[s_k z^2 + mu n_k] with the chi-square moments
    k, s, n = actions(loss, R)
    t = mu * n[-1] / (1 - s[-1])  # the one breakpoint (0 -> all attempts) in z^2
    exact = scipy.stats.chi2.cdf(t, 3) + s[-1] * scipy.stats.chi2.sf(t, 3) + mu * n[-1] * scipy.stats.chi2.sf(t, 1)
    v, _ = scalar_value(0.0, loss, R, mu)
    assert v.value == pytest.approx(exact, rel=1e-11)
    assert one_period_value(np.array([1.0]), loss, R, mu).value == pytest.approx(exact, rel=1e-11)
    assert v.rate == pytest.approx(n[-1] * scipy.stats.chi2.sf(t, 1), rel=1e-9)


def test_free_attempts_and_a_stable_loop_that_stops_transmitting():
    v, _ = scalar_value(1.0, 0.0, 2, 0.0)
    assert (v.value, v.rate, v.attempts) == (0.0, 1.0, (1,))
    small, _ = scalar_value(1.0, 0.0, 2, 1e-6)  # price -> 0: transmit nearly always, cost -> 0
    assert small.value < 2e-6 and small.rate > 0.99
    never, _ = scalar_value(0.5, 0.0, 1, 100.0)  # dearer than the open-loop error: never transmit
    assert never.value == pytest.approx(1 / (1 - 0.25), rel=1e-9) and never.rate < 1e-12
    inf, _ = scalar_value(1.1, 0.95, 1, 1.0)  # loss^R A^2 >= 1: no policy keeps the error bounded
    assert inf.value == math.inf


@pytest.mark.parametrize("a", [0.7, 1.0, 1.2])
def test_one_period_bound_is_below_the_exact_value(a):
    for mu in (0.2, 1.0, 4.0):
        exact, _ = scalar_value(a, 0.1, 2, mu)
        assert one_period_value(np.array([1.0]), 0.1, 2, mu).value < exact.value


def test_quadratic_form_moments_match_quadrature():
    w = np.array([0.3, 1.7])
    for t in (0.1, 1.0, 3.0):
        mass, part = quadform_moments(w, t)
        top = math.sqrt(t / w[0])

        def cdf(z, t=t):
            return 2 * scipy.stats.norm.pdf(z) * scipy.stats.chi2.cdf((t - w[0] * z * z) / w[1], 1)

        def moment(z, t=t):
            u = (t - w[0] * z * z) / w[1]
            inner = w[0] * z * z * scipy.stats.chi2.cdf(u, 1) + w[1] * scipy.stats.chi2.cdf(u, 3)
            return 2 * scipy.stats.norm.pdf(z) * inner

        assert mass == pytest.approx(scipy.integrate.quad(cdf, 0, top, epsabs=1e-13)[0], abs=1e-10)
        assert part == pytest.approx(scipy.integrate.quad(moment, 0, top, epsabs=1e-13)[0], abs=1e-10)
    assert quadform_moments(w, math.inf) == (1.0, pytest.approx(2.0))


# --------------------------------------------------------------------------- the network bound


def test_paper_network_bound():
    b = lower_bound(ebenv.preset("paper_network"))
    assert isinstance(b, BoundResult) and b.exact and b.budget == 5
    assert 1.07 < b.lqg_cost < 1.085  # the issue expects about 1.08; centralized simulates 1.107
    assert b.rate_per_loop.sum() == pytest.approx(5.0, rel=1e-9) and b.price > 0
    assert np.mean(b.lqg_cost_per_loop) == pytest.approx(b.lqg_cost, rel=1e-9)
    assert ebenv.lower_bound is lower_bound
    data = json.loads(dumps_json(b.to_dict()))
    assert data["lqg_cost"] == pytest.approx(b.lqg_cost) and data["name"] == "bound (average-rate relaxation)"


def test_dedicated_slots_for_everyone_cost_tr_pw():
    # M <= R without losses: every loop can be delivered every period; the bound is tr(PW) at price 0
    loops = [LoopConfig(A=1.0, B=1.0), LoopConfig(A=0.8, B=2.0, W=0.5, Q2=0.3)]
    b = lower_bound(_network(loops, R=2))
    want = [float(np.trace(lqr(lp)[0] @ lp.W)) for lp in loops]
    assert b.price == 0.0 and np.allclose(b.rate_per_loop, 1.0)
    assert b.lqg_cost == pytest.approx(np.mean(want), rel=1e-12)
    # and with losses every loop uses all R attempts while they fit the budget: the closed form
    lossy = lower_bound(_network(loops, R=5, loss=0.2))
    assert lossy.price == 0.0
    assert lossy.lqg_cost == pytest.approx(np.mean([_always_cost(lp, 0.2, 5) for lp in loops]), rel=1e-10)


def test_dedicated_slots_simulated_equal_the_bound():
    cfg = ebenv.preset("two_loops_unsaturated")  # M = 2 <= R = 5: the centralized scheduler serves both
    b = lower_bound(cfg)
    res = ebenv.simulate(cfg, CentralizedScheduler(cfg), n_networks=16, n_periods=400, seed=3)
    assert b.lqg_cost == 1.0
    assert abs(res.lqg_cost - b.lqg_cost) < 3 * res.ci["lqg_cost"]


def test_more_slots_lower_bound():
    base = [LoopConfig(A=1.0, B=1.0)] * 3 + [LoopConfig(A=0.9, B=1.0, W=2.0)]
    costs = [lower_bound(_network(base, R=r, loss=0.1)).lqg_cost for r in (1, 2, 3, 4, 6)]
    assert all(x > y for x, y in zip(costs, costs[1:]))


def test_heterogeneous_and_vector_loops():
    cfg = ebenv.preset("mixed_plants")
    b = lower_bound(cfg)
    assert b.method_per_loop == ("one-period",) * 3 + ("exact",) * 5 and not b.exact
    assert b.rate_per_loop.sum() == pytest.approx(5.0, rel=1e-9)
    double = cfg.loops[0]
    assert b.lqg_cost_per_loop[0] > float(np.trace(lqr(double)[0] @ double.W))
    # the one-period value of a vector loop against Monte Carlo of E min_k [s_k w'Gw + price n_k]
    G = lqr(double)[1].T @ (double.B.T @ lqr(double)[0] @ double.B + double.Q2) @ lqr(double)[1]
    w = np.random.default_rng(0).multivariate_normal(np.zeros(2), double.W, size=400_000)
    S = np.einsum("ni,ij,nj->n", w, G, w)
    _, s, n = actions(0.2, 3)
    mc = np.min(s[None, :] * S[:, None] + 0.3 * n[None, :], axis=1)
    wh = np.linalg.cholesky(double.W)
    v = one_period_value(np.linalg.eigvalsh(wh.T @ G @ wh), 0.2, 3, 0.3)
    assert abs(v.value - mc.mean()) < 4 * mc.std() / math.sqrt(mc.size)


def test_asynchronous_budget_is_the_frame():
    cfg = ebenv.preset("async_five_loops")  # T = 3 slots a frame for 5 loops, R = 2 each
    b = lower_bound(cfg)
    assert b.budget == 3 and b.attempts == 2 and b.rate_per_loop.sum() == pytest.approx(3.0, rel=1e-9)
    sync = lower_bound(cfg.replace(T=None, R=3))
    assert b.lqg_cost == pytest.approx(sync.lqg_cost, rel=1e-12)  # the same relaxation (loss 0: one attempt)


def test_memory_does_not_change_the_bound():
    cfg = ebenv.preset("paper_network")
    assert lower_bound(cfg.replace(memory=1)).lqg_cost == lower_bound(cfg.replace(memory=None)).lqg_cost


def test_unbounded_error_and_bad_input():
    b = lower_bound(_network([LoopConfig(A=1.1, B=1.0)] * 2, R=1, loss=0.95))
    assert b.lqg_cost == math.inf
    with pytest.raises(InvalidInputError, match="NetworkConfig"):
        lower_bound("paper_network")
    with pytest.raises(InvalidInputError, match="xtol"):
        lower_bound(ebenv.preset("paper_network"), xtol=-1.0)


# --------------------------------------------------------------------------- below every policy

_SIM = {"n_networks": 16, "n_periods": 300, "burn_in": 50, "seed": 5}


@pytest.mark.parametrize("name", ebenv.presets())
def test_bound_is_below_simulated_policies_on_every_preset(name):
    cfg = ebenv.preset(name)
    b = lower_bound(cfg)
    policies = [Always(), Threshold(1.0)]
    if cfg.channel.synchronous:
        policies.append(CentralizedScheduler(cfg))
    for trigger in policies:
        res = ebenv.simulate(cfg, trigger, **_SIM)
        assert b.lqg_cost <= res.lqg_cost + 2 * res.ci["lqg_cost"], (name, trigger)


def test_bound_is_below_the_centralized_scheduler_on_random_networks():
    rng = np.random.default_rng(16)
    for _ in range(5):
        M, R = int(rng.integers(2, 6)), int(rng.integers(1, 4))
        loss = float(rng.choice([0.0, 0.1, 0.3]))
        loops = [
            LoopConfig(A=float(rng.uniform(0.5, 1.1)), B=float(rng.uniform(0.5, 2.0)), W=float(rng.uniform(0.5, 2.0)))
            for _ in range(M)
        ]
        cfg = _network(loops, R=R, loss=loss)
        b = lower_bound(cfg)
        res = ebenv.simulate(cfg, CentralizedScheduler(cfg), **_SIM)
        assert b.lqg_cost <= res.lqg_cost + 2 * res.ci["lqg_cost"], (M, R, loss, b.lqg_cost, res.lqg_cost)
        # each loop's relaxed cost is at least what it would cost with every period delivered
        assert np.all(b.lqg_cost_per_loop >= [float(np.trace(lqr(lp)[0] @ lp.W)) for lp in loops])


def test_cli_prints_the_bound(capsys, tmp_path):
    from ebenv.cli import main

    assert main(["analyze", "--preset", "mixed_plants", "--bound"]) == 0
    text = capsys.readouterr().out
    assert "bound (average-rate relaxation)" in text and "| 0 | one-period |" in text and "| 7 | exact |" in text
    assert main(["analyze", "--preset", "paper_network", "--bound", "--json", "--out", str(tmp_path)]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["lqg_cost"] == pytest.approx(lower_bound(ebenv.preset("paper_network")).lqg_cost)
    assert json.loads((tmp_path / "bound.json").read_text())["budget"] == 5


@pytest.mark.parametrize(
    ("loop", "R", "loss"),
    [(LoopConfig(A=1.0, B=1.0), 1, 0.0), (LoopConfig(A=1.1, B=0.7, W=0.5, Q2=0.2), 3, 0.3)],
)
def test_relaxed_policy_simulated_alone_costs_what_the_bound_says(loop, R, loss):
    # the engine's timing: loop j's relaxed optimum, run alone on the channel (p_alpha = 1: every attempt is
    # its own), as an error threshold at its breakpoint, costs lqg_cost_per_loop and makes rate attempts
    b = lower_bound(_network([loop] * 4, R=R, loss=loss))
    alone = NetworkConfig((loop,), ChannelConfig(R=R, p_alpha=1.0, p_loss=loss))
    tau = b.breakpoints_per_loop[0][0]
    res = ebenv.simulate(alone, ErrorThreshold(tau**2), n_networks=32, n_periods=2000, seed=1)
    assert abs(res.lqg_cost - b.lqg_cost_per_loop[0]) < 3 * res.ci["lqg_cost"]
    _, _, n = actions(loss, R)
    assert abs(res.event_rate * n[-1] - b.rate_per_loop[0]) < 3 * n[-1] * res.ci["event_rate"]


def test_bound_is_below_the_centralized_scheduler_with_vector_loops():
    rng = np.random.default_rng(7)
    loops = []
    for _ in range(2):
        A = rng.uniform(-0.6, 0.6, size=(2, 2)) + np.eye(2) * 0.5
        A *= 1.02 / max(abs(np.linalg.eigvals(A)))  # slightly unstable
        loops.append(LoopConfig(A=A, B=rng.uniform(0.2, 1.0, size=(2, 1)), W=0.5, Q1=1.0, Q2=0.1))
    loops.append(LoopConfig(A=1.0, B=1.0, W=0.5))
    cfg = _network(loops, R=1, loss=0.1)
    b = lower_bound(cfg)
    assert b.method_per_loop == ("one-period", "one-period", "exact")
    res = ebenv.simulate(cfg, CentralizedScheduler(cfg), **_SIM)
    assert b.lqg_cost <= res.lqg_cost + 2 * res.ci["lqg_cost"]
    assert b.rate_per_loop.sum() == pytest.approx(1.0, rel=1e-8)
