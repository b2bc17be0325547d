"""The analysis at the edges: stability, rare and certain events, mixed plants, solver settings.

The acceptance criterion (docs/analysis.md, "Stability and the ends of the range"): the
analysed LQG cost is within 3% of simulation, or both are infinite, for event probabilities
from 1e-6 to 1 on stable and unstable scalar plants and on a mixed network with double
integrators. Simulation budgets are chosen so that the simulation's 95% half-width is at most
1.5% (asserted), half the tolerance: a failure is a model or code error, not noise. With
coin-flip events of the same probability at every memory index the events are independent
across loops and periods, which is exactly what the exact-contention analysis assumes, so the
analysis has no modelling error to hide behind here.
"""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest
from scipy.special import ndtr

import ebenv
from ebenv.analysis import analyze
from ebenv.analysis.events import ProbabilityModel, error_weight
from ebenv.analysis.stability import geometric_moment_sum, judge
from ebenv.config import ChannelConfig, LoopConfig, NetworkConfig
from ebenv.control import lqr
from ebenv.triggers import Always, EventProbability, Never, Threshold

COST_TOL = 0.03  # the acceptance criterion
CI_MAX = COST_TOL / 2  # simulation half-width allowed, relative

STABLE = LoopConfig(A=0.9, B=1.0, W=1.0, X0=1.0, Q1=1.0, Q2=0.0)
UNSTABLE = LoopConfig(A=1.1, B=1.0, W=1.0, X0=1.0, Q1=1.0, Q2=0.0)
DOUBLE_INTEGRATOR = LoopConfig(
    A=[[1.0, 1.0], [0.0, 1.0]], B=[[0.5], [1.0]], W=np.eye(2), X0=np.eye(2), Q1=np.eye(2), Q2=1.0
)
OPEN_LOOP_09 = 1.0 / (1.0 - 0.81)  # W / (1 - A^2): the cost of never transmitting at A = 0.9


def _stable_network() -> NetworkConfig:
    """paper_network with A = 0.9 (ten loops, R = 5, p_alpha = 0.2, F = 3)."""
    return ebenv.preset("paper_network").replace(loops=(STABLE,) * 10)


def _unstable_network() -> NetworkConfig:
    """Two A = 1.1 loops on a light channel: stable for frequent events, unstable for rare ones."""
    return NetworkConfig((UNSTABLE,) * 2, ChannelConfig(R=3, p_alpha=0.5), memory=3)


def _mixed_network() -> NetworkConfig:
    """Four A = 1.1 scalar loops and two double integrators (n = 2) on one channel."""
    return NetworkConfig((UNSTABLE,) * 4 + (DOUBLE_INTEGRATOR,) * 2, ChannelConfig(R=8, p_alpha=0.3), memory=3)


def _coin(p: float) -> EventProbability:
    return EventProbability([p] * 4)


def _assert_matches(ana_cost: float, sim_cost: float, sim_ci: float) -> None:
    assert math.isfinite(ana_cost) and math.isfinite(sim_cost)
    assert sim_ci <= CI_MAX * sim_cost, (sim_cost, sim_ci)
    assert abs(ana_cost / sim_cost - 1.0) <= COST_TOL, (ana_cost, sim_cost, sim_ci)


def _pooled(sim, loops: slice) -> tuple[float, float]:
    """Cost and 95% half-width of a group of identical loops (independent loop estimates)."""
    costs = np.asarray(sim.lqg_cost_per_loop)[loops]
    cis = np.asarray(sim.ci["lqg_cost_per_loop"])[loops]
    return float(costs.mean()), float(np.sqrt(np.sum(cis**2)) / costs.size)


# --------------------------------------------------------------------------- closed forms


def _coin_flip_cost_scalar(A: float, h: float) -> float:
    """Scalar plant, W = 1, Q1 = 1, Q2 = 0 (P = 1, M = A^2), delivery rate h per period:
    E[eps^2] = sum_d (1-h)^d h (1 - A^(2d)) / (1 - A^2) summed by hand."""
    q = 1.0 - h
    return 1.0 + A * A * (1.0 - h / (1.0 - q * A * A)) / (1.0 - A * A)


def _coin_flip_cost_double_integrator(h: float) -> float:
    """The double integrator's cost from polynomial moments of the geometric law (no Stein
    equation): tr(M V_d) is a cubic in d for A = [[1, 1], [0, 1]], W = I."""
    P, _ = lqr(DOUBLE_INTEGRATOR)
    Mw = error_weight(DOUBLE_INTEGRATOR)
    q = 1.0 - h
    # tr(M V_d) = sum_{i<d} M11 (1 + i^2) + 2 M12 i + M22
    m11, m12, m22 = Mw[0, 0], Mw[0, 1], Mw[1, 1]
    # sum_{i<d} 1 = d, sum i = d(d-1)/2, sum i^2 = (d-1) d (2d-1)/6, as a1 d + a2 d^2 + a3 d^3
    a1 = m11 + m22 - m12 + m11 / 6.0
    a2 = m12 - m11 / 2.0
    a3 = m11 / 3.0
    s1 = q / h**2  # sum_d d q^d
    s2 = q * (1 + q) / h**3
    s3 = q * (1 + 4 * q + q * q) / h**4
    return float(np.trace(P @ DOUBLE_INTEGRATOR.W)) + h * (a1 * s1 + a2 * s2 + a3 * s3)


@pytest.mark.parametrize("p", [0.0, 1e-9, 1e-6, 1e-3, 0.01, 0.3, 1.0])
def test_coin_flip_cost_closed_form_stable_plant(p):
    """Against the hand-summed series over the whole range, both ends included."""
    res = analyze(_stable_network(), trigger=_coin(p))
    h = res.delivery_prob * p
    assert res.stable and res.stable_per_loop.all() and res.stability_reason_per_loop == [None] * 10
    assert res.lqg_cost == pytest.approx(_coin_flip_cost_scalar(0.9, h), rel=1e-10)


def test_the_ends_of_the_range():
    never = analyze(_stable_network(), trigger=Never())
    assert never.lqg_cost == pytest.approx(OPEN_LOOP_09, rel=1e-12)  # open-loop variance
    rare = analyze(_stable_network(), trigger=_coin(1e-6))
    assert rare.lqg_cost == pytest.approx(OPEN_LOOP_09, rel=1e-5)  # continuous at 0, no inf
    # always delivered (one loop, p_alpha = 1): the one-step cost tr(P W), for any plant
    alone = ChannelConfig(R=1, p_alpha=1.0)
    for loop in (STABLE, UNSTABLE, DOUBLE_INTEGRATOR):
        res = analyze(NetworkConfig((loop,), alone, memory=3), trigger=Always())
        assert res.delivery_prob == 1.0 and res.stable
        assert res.lqg_cost == pytest.approx(float(np.trace(lqr(loop)[0] @ loop.W)), rel=1e-12)


@pytest.mark.parametrize("p", [1e-6, 1e-3, 0.01, 0.5])
def test_double_integrator_closed_form(p):
    res = analyze(_mixed_network(), trigger=_coin(p))
    h = res.delivery_prob_per_loop[4] * p
    # 1e-9: the polynomial sums lose ~1e-10 relative at h = 1e-6 (terms of size h^-4)
    np.testing.assert_allclose(res.lqg_cost_per_loop[4:], _coin_flip_cost_double_integrator(h), rtol=1e-9)


def test_random_walk_never_transmitting_is_unstable():
    """paper_network (A = 1) under prob:0: a random walk, infinite cost (was 1.0)."""
    res = analyze(ebenv.preset("paper_network"), trigger=_coin(0.0))
    assert res.lqg_cost == math.inf and not res.stable
    assert not res.stable_per_loop.any()
    assert "lambda_F = 1" in res.stability_reason_per_loop[0]
    # ... while any positive event probability makes it stable, with cost W (1 + E[d])
    rare = analyze(ebenv.preset("paper_network"), trigger=_coin(1e-6))
    assert rare.stable and rare.lqg_cost == pytest.approx(1.0 + rare.mean_delay, rel=1e-9)


def test_stability_criterion_coin_flips():
    """stable_per_loop is exactly rho(A)^2 (1 - c p_F) < 1, with the numbers in the reason."""
    cfg = _unstable_network()
    for p in (1e-6, 0.01, 0.1, 0.2, 0.3, 0.6, 1.0):
        res = analyze(cfg, trigger=EventProbability([0.5, 0.5, 0.5, p]))
        growth = 1.21 * (1.0 - res.delivery_prob * p)
        assert res.stable == (growth < 1.0)
        assert (res.lqg_cost == math.inf) == (growth >= 1.0)
        if growth >= 1.0:
            assert "1.21 *" in res.stability_reason_per_loop[0] and ">= 1" in res.stability_reason_per_loop[0]
    verdict = judge(1.21, 0.95)
    assert not verdict.stable and verdict.growth == pytest.approx(1.1495)
    assert judge(1.21, 1.0, reachable=False).stable  # index F never reached: always stable


def test_geometric_moment_sum_matches_the_series():
    A = np.array([[1.0, 1.0], [0.0, 1.0]])
    W = np.eye(2)
    V0 = np.diag([2.0, 0.5])
    rate = 0.05
    V, total = V0.copy(), np.zeros((2, 2))
    for n in range(4000):  # (1 - rate)^4000 ~ 1e-89
        total += rate * (1 - rate) ** n * V
        V = A @ V @ A.T + W
    np.testing.assert_allclose(geometric_moment_sum(A, V0, W, rate), total, rtol=1e-10)
    np.testing.assert_allclose(geometric_moment_sum(np.array([[0.9]]), V0[:1, :1], W[:1, :1], 0.0), [[OPEN_LOOP_09]])


# --------------------------------------------------------------------------- against simulation


@pytest.mark.parametrize("p", [0.0, 1e-6, 1e-3, 0.01, 0.1, 1.0])
def test_stable_plant_matches_simulation(p):
    cfg = _stable_network()
    ana = analyze(cfg, trigger=_coin(p))
    sim = ebenv.simulate(cfg, _coin(p), n_networks=64, n_periods=2000, seed=11)
    assert not sim.diverged
    _assert_matches(ana.lqg_cost, sim.lqg_cost, sim.ci["lqg_cost"])


@pytest.mark.parametrize("p", [0.0, 1e-6, 1e-3, 0.01, 0.1, 0.6, 1.0])
def test_unstable_plant_matches_simulation(p):
    cfg = _unstable_network()
    ana = analyze(cfg, trigger=_coin(p))
    if p < 0.5:  # 1.21 (1 - c p) >= 1: not mean-square stable
        assert ana.lqg_cost == math.inf and not ana.stable
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the simulator's DivergenceWarning, when it diverges
            sim = ebenv.simulate(cfg, _coin(p), n_networks=32, n_periods=2000, seed=11)
        if p <= 0.01:  # the state overflows within the run: the simulator says so
            assert sim.diverged and sim.lqg_cost == math.inf
        else:
            # p = 0.1: deliveries every ~12 periods keep every path finite, but the squared
            # state has no mean (1.21 * 0.914 > 1): the estimate does not settle, its
            # half-width is as large as itself
            assert sim.diverged or sim.ci["lqg_cost"] > 0.5 * sim.lqg_cost
        return
    sim = ebenv.simulate(cfg, _coin(p), n_networks=256, n_periods=2000, seed=11)
    assert ana.stable and not sim.diverged
    _assert_matches(ana.lqg_cost, sim.lqg_cost, sim.ci["lqg_cost"])


def test_mixed_network_matches_simulation_per_loop():
    """Four A = 1.1 loops and two double integrators: per-loop costs, no nan anywhere."""
    cfg = _mixed_network()
    p = 1.0
    ana = analyze(cfg, trigger=_coin(p))
    assert ana.stable and np.all(np.isfinite(ana.lqg_cost_per_loop))
    sim = ebenv.simulate(cfg, _coin(p), n_networks=640, n_periods=2000, seed=11)
    assert not sim.diverged
    for group in (slice(0, 4), slice(4, 6)):
        cost, ci = _pooled(sim, group)
        _assert_matches(float(np.mean(ana.lqg_cost_per_loop[group])), cost, ci)


@pytest.mark.parametrize("p", [1e-6, 1e-3, 0.1])
def test_mixed_network_rare_events(p):
    """The scalar loops are unstable (inf, also in simulation); the double integrators stay
    finite (their closed form is checked above: their stationary cost, 1e18 at p = 1e-6, is
    out of any simulation's reach)."""
    cfg = _mixed_network()
    ana = analyze(cfg, trigger=_coin(p))
    assert list(ana.stable_per_loop) == [False] * 4 + [True] * 2 and not ana.stable
    assert np.all(ana.lqg_cost_per_loop[:4] == math.inf) and ana.lqg_cost == math.inf
    assert np.all(np.isfinite(ana.lqg_cost_per_loop[4:]))
    assert ana.stability_reason_per_loop[4:] == [None, None]
    if p <= 1e-3:
        with pytest.warns(Warning):
            sim = ebenv.simulate(cfg, _coin(p), n_networks=8, n_periods=2000, seed=11)
        assert list(sim.diverged_per_loop[:4]) == [True] * 4


# --------------------------------------------------------------------------- thresholds


def test_threshold_on_memory_limited_error_can_be_unstable():
    """F = 1: the trigger sees one fresh noise, so g_F = 2 Phi(-sqrt(Delta)) whatever the
    error is; large thresholds on A = 1.1 leave the error to grow (rho^2 (1 - c g_F) >= 1)."""
    cfg = _unstable_network().replace(memory=1)
    for delta in (0.25, 1.0, 2.0, 4.0, 9.0):
        res = analyze(cfg, trigger=Threshold(delta))
        g_F = 2.0 * ndtr(-math.sqrt(delta))
        assert res.event_prob[-1] == pytest.approx(g_F, abs=1e-12)
        growth = 1.21 * (1.0 - res.delivery_prob * g_F)
        assert res.stable == (growth < 1.0) and (res.lqg_cost == math.inf) == (growth >= 1.0)
    with pytest.warns(Warning):
        sim = ebenv.simulate(cfg, Threshold(9.0), n_networks=16, n_periods=2000, seed=11)
    assert sim.diverged


def test_threshold_window_operator_verdict():
    """F = 3 on A = 1.1: the verdict uses the window operator's spectral radius."""
    cfg = _unstable_network()
    big = analyze(cfg, trigger=Threshold(16.0))
    assert not big.stable and big.lqg_cost == math.inf and "rho(T_F)" in big.stability_reason_per_loop[0]
    small = analyze(cfg, trigger=Threshold(0.5))
    assert small.stable and math.isfinite(small.lqg_cost)


def test_threshold_rare_events_on_stable_plant():
    """Large thresholds on A = 0.9: rare events; the cost tends to the open-loop one."""
    cfg = _stable_network()
    far = analyze(cfg, trigger=Threshold(1e4))
    assert far.event_rate < 1e-12 and far.lqg_cost == pytest.approx(OPEN_LOOP_09, rel=1e-6)
    ana = analyze(cfg, trigger=Threshold(25.0))
    assert 1e-6 < ana.event_rate < 1e-2
    sim = ebenv.simulate(cfg, Threshold(25.0), n_networks=64, n_periods=2000, seed=11)
    _assert_matches(ana.lqg_cost, sim.lqg_cost, sim.ci["lqg_cost"])


# --------------------------------------------------------------------------- solver settings, output


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"max_iter": 0}, "max_iter"),
        ({"max_iter": -3}, "max_iter"),
        ({"max_iter": 2.5}, "max_iter"),
        ({"max_iter": True}, "max_iter"),
        ({"tol": -1}, "tol"),
        ({"tol": 0.0}, "tol"),
        ({"tol": math.nan}, "tol"),
        ({"tol": math.inf}, "tol"),
        ({"tol": "1e-9"}, "tol"),
        ({"delay_len": 0}, "delay_len"),
    ],
)
def test_bad_solver_settings_are_value_errors(kwargs, name):
    with pytest.raises(ValueError, match=name):
        analyze(ebenv.preset("paper_network"), trigger=Threshold(1.0), **kwargs)


def test_non_convergence_is_reported_not_raised():
    """A tolerance below what rounding allows (1e-300): ``converged=False``, not an exception
    (the per-offset fixed points of async_five_loops stop at residuals ~1e-34)."""
    cfg = ebenv.preset("async_five_loops")
    g = [0.31, 0.51, 0.6, 0.7]
    with pytest.warns(RuntimeWarning, match="did not converge"):
        res = analyze(cfg, event_probs=g, contention="bianchi", tol=1e-300, max_iter=1)
    assert res.converged is False and res.residual > 1e-300
    ok = analyze(cfg, event_probs=g, contention="bianchi", max_iter=1)  # the fallback converges
    assert ok.converged and ok.residual <= 1e-12


def test_to_dict_plain_values_with_inf():
    res = analyze(_mixed_network(), trigger=_coin(1e-3))
    d = res.to_dict()
    assert d["lqg_cost"] == math.inf and isinstance(d["lqg_cost"], float)
    assert d["stable"] is False and d["stable_per_loop"] == [False] * 4 + [True] * 2
    assert isinstance(d["stability_reason_per_loop"][0], str) and d["stability_reason_per_loop"][5] is None
    json.dumps(d)  # inf is allowed by the default encoder; the writer makes strict JSON


def test_event_probabilities_alone_do_not_judge_stability():
    res = analyze(_unstable_network(), event_probs=[0.01] * 4)
    assert res.lqg_cost is None and res.stable is None and res.stable_per_loop is None


def test_offset_average_with_an_unstable_loop_has_no_nan():
    cfg = ebenv.preset("async_five_loops")
    loops = (UNSTABLE,) + cfg.loops[1:]
    res = analyze(cfg.replace(loops=loops), trigger=_coin(0.01))
    assert res.mode == "async_offset_average"
    assert res.lqg_cost_per_loop[0] == math.inf and np.all(np.isfinite(res.lqg_cost_per_loop[1:]))
    assert not np.any(np.isnan(res.lqg_cost_per_loop)) and res.lqg_cost == math.inf


def test_probability_model_ignores_truncation():
    """No truncated series: the closed form does not depend on the old max_delay."""
    a = ProbabilityModel(STABLE, [1e-6] * 4, max_delay=10).lqg_cost(0.7)
    assert a == pytest.approx(_coin_flip_cost_scalar(0.9, 0.7e-6), rel=1e-10)
