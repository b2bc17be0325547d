"""Unit tests of the analytical evaluator (ebenv.analysis): no simulator involved."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
from scipy.special import ndtr

import ebenv
from ebenv.analysis import (
    GridModel,
    MonteCarloModel,
    ProbabilityModel,
    analyze,
    attempt_probs,
    delay_pmf,
    delivery_prob,
    interdelivery_pmf,
    mean_delay,
    optimize_threshold,
    solve_fixed_point,
    solve_network,
    stationary,
    thresholds_for_event_probs,
)
from ebenv.analysis.contention import exact_contention, others_pmf
from ebenv.analysis.coupling import (
    busy_async_average,
    busy_async_offsets,
    busy_synchronous,
    product_excluding_self,
)
from ebenv.config import ChannelConfig, LoopConfig, NetworkConfig
from ebenv.triggers import EventProbability, Threshold

SCALAR = LoopConfig(A=1.0, B=1.0, W=1.0, X0=1.0, Q1=1.0, Q2=0.0)


# --------------------------------------------------------------------------- Table 1


def test_table1_analysis_column():
    """The paper's Table 1: event probabilities [0.3171, 0.5138] (F = 1 in the chain)."""
    res = analyze(ebenv.preset("paper_network"), event_probs=[0.3171, 0.5138], contention="bianchi")
    assert res.reliability == pytest.approx(0.1872, abs=1e-4)
    assert res.reliability == pytest.approx(0.18718, abs=1e-5)
    expected = [0.59437, 0.56205, 0.52774, 0.49168, 0.45419]
    np.testing.assert_allclose(res.busy_prob, expected, atol=1e-4)
    np.testing.assert_allclose(res.busy_prob, [0.5944, 0.5620, 0.5277, 0.4917, 0.4542], atol=1e-4)
    assert res.converged and res.residual < 1e-10 and res.iterations >= 1
    assert res.lqg_cost is None  # event probabilities alone do not fix the error distribution
    assert res.memory == 1


# --------------------------------------------------------------------------- chain


def _brute_stationary(g: np.ndarray, c: float) -> np.ndarray:
    F = g.size - 1
    P = np.zeros((F + 1, F + 1))
    for m in range(F + 1):
        h = c * g[m]
        P[m, 0] += h
        P[m, min(m + 1, F)] += 1.0 - h
    w, v = np.linalg.eig(P.T)
    pi = np.real(v[:, np.argmin(np.abs(w - 1.0))])
    return pi / pi.sum()


@pytest.mark.parametrize("F", [0, 1, 2, 5])
def test_stationary_matches_transition_matrix(F):
    rng = np.random.default_rng(F)
    for _ in range(5):
        g = rng.uniform(0.05, 1.0, F + 1)
        c = rng.uniform(0.05, 1.0)
        np.testing.assert_allclose(stationary(g, c), _brute_stationary(g, c), atol=1e-12)


def test_stationary_corner_cases():
    np.testing.assert_allclose(stationary([0.3, 0.0], 0.5), [0.0, 1.0])  # never leaves F
    np.testing.assert_allclose(stationary([0.3, 0.5], 0.0), [0.0, 1.0])  # never delivered
    np.testing.assert_allclose(stationary([1.0, 0.2, 0.5], 1.0), [1.0, 0.0, 0.0])  # always delivered
    batch = stationary(np.array([[0.3, 0.5], [0.1, 0.9]]), np.array([0.4, 0.7]))
    assert batch.shape == (2, 2)
    np.testing.assert_allclose(batch.sum(axis=1), 1.0)


def _enumerate_stages(p_alpha, busy, p_loss):
    """Brute force over every stage outcome: P(transmit in r | event) and P(delivery | event)."""
    R = len(p_alpha)
    a = np.zeros(R)
    deliver = 0.0
    outcomes = ["silent", "collide", "lost", "ok"]
    for seq in itertools.product(outcomes, repeat=R):
        prob, done = 1.0, False
        for r, o in enumerate(seq):
            if done:
                continue
            pa, pb = p_alpha[r], busy[r]
            prob *= {
                "silent": 1 - pa,
                "collide": pa * pb,
                "lost": pa * (1 - pb) * p_loss,
                "ok": pa * (1 - pb) * (1 - p_loss),
            }[o]
            if o == "ok":
                done = True
        if prob == 0:
            continue
        # count transmissions of this sequence (a sequence that ended early repeats its tail:
        # weight it once by only counting sequences whose tail after delivery is all "silent")
        end = seq.index("ok") if "ok" in seq else R
        if any(o != "silent" for o in seq[end + 1 :]):
            continue
        for r in range(end + 1 if end < R else R):
            if seq[r] != "silent":
                a[r] += prob
        deliver += prob if end < R else 0.0
    return a, deliver


def test_attempt_and_delivery_probabilities_brute_force():
    p_alpha = np.array([0.3, 0.6, 1.0])
    busy = np.array([0.5, 0.2, 0.7])
    for p_loss in (0.0, 0.25):
        a, s = attempt_probs(p_alpha, busy, p_loss)
        a_bf, c_bf = _enumerate_stages(p_alpha, busy, p_loss)
        np.testing.assert_allclose(a, a_bf, atol=1e-12)
        assert delivery_prob(p_alpha, busy, p_loss) == pytest.approx(c_bf, abs=1e-12)


def test_delay_distributions():
    g, c = np.array([0.3, 0.5, 0.7]), 0.4
    n = 400
    pmf = delay_pmf(g, c, n)
    pi = stationary(g, c)
    rel = c * np.sum(pi * g)
    assert pmf[0] == pytest.approx(rel)
    assert pmf.sum() == pytest.approx(1.0, abs=1e-12)
    assert mean_delay(g, c) == pytest.approx(np.sum(np.arange(n) * pmf), rel=1e-10)
    inter = interdelivery_pmf(g, c, n)
    assert inter[0] == 0.0 and inter.sum() == pytest.approx(1.0, abs=1e-12)
    # renewal: mean inter-delivery time = 1 / reliability
    assert np.sum(np.arange(n) * inter) == pytest.approx(1.0 / rel, rel=1e-10)
    # the stationary P(d = z) is the reliability times the survival, i.e. P(tau > z)
    np.testing.assert_allclose(pmf[1:50], rel * (1.0 - np.cumsum(inter))[1:50], atol=1e-14)
    assert math.isinf(float(mean_delay([0.0, 0.0], 0.5)))


def test_paper_retransmission_recursion_is_wrong():
    """Section V-C: p_(I,m) = prod_r(p_alpha p_r + q_alpha) p_gamma,m p_(I,m-1) is not the chain."""
    g = np.array([0.3171, 0.5138, 0.6])
    p_alpha, busy = np.full(5, 0.2), np.array([0.59, 0.56, 0.53, 0.49, 0.45])
    fail = np.prod(p_alpha * busy + (1 - p_alpha))  # all R stages fail
    c = 1 - fail
    paper = np.ones(3)
    paper[1] = fail * g[1] * paper[0]
    paper[2] = fail * g[2] / (1 - fail * g[2]) * paper[1]
    paper /= paper.sum()
    right = np.ones(3)
    right[1] = (1 - g[0] * c) * right[0]  # survival factor: 1 - p_gamma (1 - prod)
    right[2] = (1 - g[1] * c) / (g[2] * c) * right[1]
    right /= right.sum()
    np.testing.assert_allclose(stationary(g, c), right, atol=1e-12)
    assert np.max(np.abs(paper - right)) > 0.3


# --------------------------------------------------------------------------- coupling


def test_product_excluding_self_brute_force():
    rng = np.random.default_rng(1)
    free = rng.uniform(0, 1, (4, 3))
    free[1, 2] = 0.0
    counts = np.array([1, 3, 2, 1])[:, None]
    out = product_excluding_self(free, counts, axis=0)
    for a in range(4):
        brute = np.prod([free[b] ** (counts[b, 0] - (a == b)) for b in range(4)], axis=0)
        np.testing.assert_allclose(out[a], brute, atol=1e-14)


def test_busy_sync_and_offsets_brute_force():
    rng = np.random.default_rng(2)
    M, R, T = 4, 2, 3
    tx = rng.uniform(0, 0.5, (M, R))
    ones = np.ones(M)
    sync = busy_synchronous(tx, ones)
    for j in range(M):
        for r in range(R):
            assert sync[j, r] == pytest.approx(1 - np.prod([1 - tx[i, r] for i in range(M) if i != j]))
    offsets = np.array([0, 2, 1, 2])
    busy = busy_async_offsets(tx, ones, offsets, T)
    for j in range(M):
        for r in range(R):
            slot = (offsets[j] + r) % T
            free = 1.0
            for i in range(M):
                if i == j:
                    continue
                for rr in range(R):
                    if (offsets[i] + rr) % T == slot:
                        free *= 1 - tx[i, rr]
            assert busy[j, r] == pytest.approx(1 - free)
    # aligned offsets behave like a synchronous network
    np.testing.assert_allclose(busy_async_offsets(tx, ones, np.zeros(M, int), T), sync)


def test_busy_async_average_is_the_offset_average_for_two_loops():
    """With M = 2 the busy probability is linear in the other loop's slot load: the average over
    the other loop's offset is exactly (1/T) sum_r tx_r (not (1/R) ...)."""
    tx = np.array([[0.3, 0.2, 0.1], [0.25, 0.15, 0.05]])
    T = 5
    avg = busy_async_average(tx, np.ones(2), T)
    per_offset = [busy_async_offsets(tx, np.ones(2), np.array([0, o]), T)[0] for o in range(T)]
    np.testing.assert_allclose(avg[0], np.mean(per_offset, axis=0), atol=1e-14)
    assert avg[0, 0] == pytest.approx(tx[1].sum() / T)


def _deliver_two_loops(e: float, p: np.ndarray) -> float:
    """P(tagged loop delivered | it has an event), other loop has an event w.p. e (no loss)."""
    total = 0.0
    for other in (0, 1):
        w = e if other else 1.0 - e

        def go(r: int, other_active: bool, prob: float) -> float:
            if r == len(p):
                return 0.0
            out = 0.0
            for t, o in itertools.product((0, 1), repeat=2):
                if o and not other_active:
                    continue
                q = (p[r] if t else 1 - p[r]) * ((p[r] if o else 1 - p[r]) if other_active else 1.0)
                if t and not o:
                    out += prob * q
                elif o and not t:
                    out += go(r + 1, False, prob * q)
                else:
                    out += go(r + 1, other_active, prob * q)
            return out

        total += w * go(0, bool(other), 1.0)
    return total


def test_exact_contention_brute_force():
    """Two loops, R = 3: enumerate every transmission pattern."""
    e, p = 0.6, np.array([0.5, 0.7, 0.2])
    c, busy, tx = exact_contention(np.array([e]), np.array([2]), p)
    assert c[0] == pytest.approx(_deliver_two_loops(e, p), abs=1e-12)
    assert busy.shape == (1, 3) and tx.shape == (1, 3)
    # a stage-1 transmission collides iff the other loop has an event and transmits
    assert busy[0, 0] == pytest.approx(e * p[0])
    pmf = others_pmf(np.array([0.2, 0.5]), np.array([2, 3]))
    assert pmf.shape == (2, 5)
    np.testing.assert_allclose(pmf.sum(axis=1), 1.0)


# --------------------------------------------------------------------------- fixed point


def test_fixed_point_corner_cases():
    p_alpha = np.full(3, 0.4)
    # one loop: never busy
    sol = solve_network(np.array([[0.5, 0.5]]), np.array([1.0]), p_alpha)
    np.testing.assert_allclose(sol.busy, 0.0)
    assert sol.c[0, 0] == pytest.approx(1 - 0.6**3)
    # no events: nothing is ever delivered nor busy
    sol = solve_network(np.array([[0.0, 0.0]]), np.array([5.0]), p_alpha)
    np.testing.assert_allclose(sol.busy, 0.0)
    np.testing.assert_allclose(sol.reliability, 0.0)
    # always an event, p_alpha = 1: every slot collides
    sol = solve_network(np.array([[1.0, 1.0]]), np.array([3.0]), np.ones(2))
    np.testing.assert_allclose(sol.busy, 1.0)
    np.testing.assert_allclose(sol.reliability, 0.0)
    # p_alpha = 1, one loop: always delivered
    sol = solve_network(np.array([[1.0, 1.0]]), np.array([1.0]), np.ones(2))
    np.testing.assert_allclose(sol.reliability, 1.0)


def test_fixed_point_batched_equals_single():
    rng = np.random.default_rng(3)
    B, K, R = 6, 3, 4
    g = rng.uniform(0.1, 0.9, (B, K, 3))
    counts = rng.integers(1, 5, (B, K)).astype(float)
    alpha = rng.uniform(0.1, 0.9, (B, R))
    batch = solve_network(g, counts, alpha)
    for b in range(B):
        single = solve_network(g[b], counts[b], alpha[b])
        np.testing.assert_allclose(batch.busy[b], single.busy[0], atol=1e-10)
    assert np.all(batch.fixed_point.converged)
    assert np.all(batch.fixed_point.residual <= 1e-12)


def test_fixed_point_reports_failure():
    with pytest.raises(RuntimeError, match="did not converge"):
        solve_fixed_point(lambda x, rows: 1.0 - x, np.zeros((1, 1)), tol=-1.0, max_iter=3)
    res = solve_fixed_point(lambda x, rows: 1.0 - x, np.zeros((2, 1)), tol=1e-12)
    np.testing.assert_allclose(res.x, 0.5)
    with pytest.raises(ValueError):
        solve_network(np.array([[0.5, 1.5]]), np.array([2.0]), np.full(2, 0.3))
    with pytest.raises(ValueError):
        solve_network(np.array([[0.5, 0.5]]), np.array([2.0]), np.full(2, 0.3), mode="async_offsets", T=2)


# --------------------------------------------------------------------------- thresholds


@pytest.mark.parametrize(
    "loop, delta, F",
    [
        (SCALAR, 1.0, 1),
        (SCALAR, 1.0, 2),
        (LoopConfig(A=0.9, B=1.0, W=2.0, Q1=1.0, Q2=0.3), (0.5, 1.5, 3.0), 2),
        (SCALAR, (0.5, 1.0, 2.0, 3.0), 3),
    ],
)
def test_grid_model_matches_monte_carlo(loop, delta, F):
    c = np.array([0.35, 0.8])
    grid = GridModel(loop, delta, F).event_probs(c)
    mc = MonteCarloModel(loop, delta, F, paths=20000, seed=4)
    for i, ci in enumerate(c):
        g_mc = mc.event_probs(ci)
        se = mc.event_probs_se
        assert np.all(np.abs(grid[i] - g_mc) <= 4.5 * se + 1e-4), (grid[i], g_mc, se)
    gm = GridModel(loop, delta, F)
    assert gm.error_moment(0.6) == pytest.approx(mc.error_moment(0.6), rel=0.03)


def test_memory_one_event_probabilities_closed_form():
    gm = GridModel(SCALAR, (1.0, 2.0), 1)
    np.testing.assert_allclose(gm.event_probs(0.3), [2 * ndtr(-1.0), 2 * ndtr(-math.sqrt(2.0))], atol=1e-12)


def test_grid_convergence_in_cells():
    a = GridModel(SCALAR, 1.0, 2, cells=240).event_probs(0.5)
    b = GridModel(SCALAR, 1.0, 2, cells=960).event_probs(0.5)
    np.testing.assert_allclose(a, b, atol=2e-4)


def test_probability_model_cost_closed_form():
    """Coin-flip events with A = 1: E[xtilde^2] = W E[d_k], so the cost is W (1 + E[d])."""
    p = [0.4]
    model = ProbabilityModel(SCALAR, p)
    c = 0.7
    assert model.lqg_cost(c) == pytest.approx(1.0 + float(mean_delay(np.array(p), c)), rel=1e-9)


# --------------------------------------------------------------------------- analyze API


def test_analyze_threshold_result_fields_and_json():
    res = analyze(ebenv.preset("two_loops_no_retx"), trigger=Threshold(1.0))
    d = res.to_dict()
    json.dumps(d)
    assert len(res.event_prob) == ebenv.preset("two_loops_no_retx").memory + 1
    assert res.reliability_per_loop.shape == (2,)
    assert res.busy_prob.shape == (1,) and res.busy_prob_per_loop.shape == (2, 1)
    assert res.delay_pmf[0] == pytest.approx(res.reliability)
    assert res.lqg_cost is not None and res.lqg_cost > 1.0
    assert res.converged
    # duck typing: any object with .delta works
    duck = type("Duck", (), {"delta": 1.0})()
    assert analyze(ebenv.preset("two_loops_no_retx"), trigger=duck).reliability == pytest.approx(res.reliability)


def test_analyze_input_validation():
    cfg = ebenv.preset("two_loops_no_retx")
    with pytest.raises(ValueError):
        analyze(cfg)
    with pytest.raises(ValueError):
        analyze(cfg, event_probs=[0.5], trigger=Threshold(1.0))
    with pytest.raises(ValueError):
        analyze(cfg, event_probs=[0.5, 1.2])
    with pytest.raises(ValueError):
        analyze(cfg, trigger=object())
    with pytest.raises(ValueError):
        analyze(ebenv.preset("async_five_loops"), event_probs=[0.5, 0.5], contention="exact")


def test_event_probability_trigger_has_a_cost():
    cfg = ebenv.preset("two_loops_unsaturated")
    res = analyze(cfg, trigger=EventProbability([0.3, 0.5, 0.6, 0.7]))
    assert res.lqg_cost is not None and math.isfinite(res.lqg_cost)
    same = analyze(cfg, event_probs=[0.3, 0.5, 0.6, 0.7])
    assert same.reliability == pytest.approx(res.reliability)


def test_heterogeneous_loops_and_per_loop_triggers():
    loops = (SCALAR, LoopConfig(A=0.8, B=1.0, W=0.5, Q1=2.0, Q2=0.1), SCALAR)
    cfg = NetworkConfig(loops, ChannelConfig(R=2, p_alpha=0.3), memory=2)
    res = analyze(cfg, trigger=[Threshold(1.0), Threshold(0.5), Threshold(2.0)])
    assert res.reliability_per_loop.shape == (3,)
    assert len(set(np.round(res.reliability_per_loop, 8))) == 3
    assert res.reliability == pytest.approx(np.mean(res.reliability_per_loop))
    g = np.array([[0.2, 0.4, 0.5], [0.3, 0.3, 0.3], [0.9, 0.9, 0.9]])
    res = analyze(cfg, event_probs=g)
    np.testing.assert_allclose(res.event_prob_per_loop, g, atol=1e-12)


def test_async_modes():
    base = ebenv.preset("async_five_loops")
    g = [0.3, 0.45, 0.5, 0.53]
    avg = analyze(base, event_probs=g, contention="bianchi")
    mf = analyze(base, event_probs=g, async_method="mean_field")
    assert avg.mode == "async_offset_average" and avg.n_offset_combinations == math.comb(5 + 2, 2)
    assert mf.mode == "async_average"
    assert abs(avg.reliability - mf.reliability) < 0.01
    # aligned given offsets behave like the synchronous network with the same R (Bianchi)
    aligned = analyze(base.replace(offsets=(0,) * 5), event_probs=g)
    sync = analyze(base.replace(T=None, offsets=None), event_probs=g, contention="bianchi")
    assert aligned.reliability == pytest.approx(sync.reliability, abs=1e-12)
    spread = analyze(base.replace(offsets=(0, 1, 2, 0, 1)), event_probs=g)
    assert spread.mode == "async_offsets" and spread.reliability > aligned.reliability


def test_exact_contention_reduces_to_bianchi_without_retransmissions():
    cfg = ebenv.preset("two_loops_no_retx")
    g = [0.3, 0.45, 0.5, 0.53]
    a = analyze(cfg, event_probs=g, contention="bianchi")
    b = analyze(cfg, event_probs=g, contention="exact")
    assert a.reliability == pytest.approx(b.reliability, abs=1e-12)


def test_inverse_thresholds_round_trip():
    cfg = ebenv.preset("paper_network").replace(memory=2)
    deltas = (0.8, 1.2, 1.6)
    res = analyze(cfg, trigger=Threshold(deltas))
    found = thresholds_for_event_probs(cfg, res.event_prob)
    np.testing.assert_allclose(found, deltas, atol=2e-3)


def test_optimize_threshold_reliability():
    cfg = ebenv.preset("two_loops_no_retx").replace(memory=1)
    best = optimize_threshold(cfg, "reliability", bounds=(0.0, 4.0), grid=9)
    assert best.value == pytest.approx(best.analysis.reliability)
    for d in (0.0, 1.0, 2.0, 4.0):
        assert analyze(cfg, trigger=Threshold(d)).reliability <= best.value + 1e-9
    cost = optimize_threshold(cfg, "lqg_cost", bounds=(0.0, 4.0), grid=9)
    for d in (0.0, 1.0, 2.0, 4.0):
        assert analyze(cfg, trigger=Threshold(d)).lqg_cost >= cost.value - 1e-9


def test_lqg_cost_can_be_skipped_without_changing_the_rest():
    import ebenv as _ebenv
    from ebenv.analysis import analyze as _analyze
    from ebenv.triggers import Threshold as _Threshold

    cfg = _ebenv.preset("paper_network")
    full = _analyze(cfg, trigger=_Threshold(1.5))
    fast = _analyze(cfg, trigger=_Threshold(1.5), lqg=False)
    assert fast.lqg_cost is None and full.lqg_cost is not None
    assert fast.reliability == full.reliability
    assert np.array_equal(fast.busy_prob, full.busy_prob)


# --------------------------------------------------------------------------- triggers as the analysis sees them


def test_triggers_describe_themselves_to_the_analysis():
    from ebenv.triggers import Always, AnalysisModel, Never

    assert Threshold(1.5).analysis_model() == AnalysisModel("threshold", (1.5,))
    assert Threshold([0.5, 2.0]).analysis_model() == AnalysisModel("threshold", (0.5, 2.0))
    assert EventProbability([0.1, 0.4]).analysis_model() == AnalysisModel("probability", (0.1, 0.4))
    assert Always().analysis_model() == AnalysisModel("always", (1.0,))
    assert Never().analysis_model() == AnalysisModel("never", (0.0,))


@pytest.mark.parametrize("name", ["periodic", "random", "learned"])
def test_triggers_the_analysis_cannot_model_are_refused(name):
    from ebenv.triggers import Periodic, Random

    trig = {"periodic": Periodic(3), "random": Random(0.2), "learned": lambda obs: obs.pred_error_sq > 1.0}[name]
    if name != "learned":
        with pytest.raises(ValueError, match="Threshold, EventProbability, Always, Never or RoundRobin"):
            trig.analysis_model()
    with pytest.raises(ValueError, match="Threshold, EventProbability, Always, Never or RoundRobin"):
        analyze(ebenv.preset("two_loops_no_retx"), trigger=trig)


def test_object_with_analysis_model_is_read_through_it():
    from ebenv.triggers import AnalysisModel

    class Custom:
        def analysis_model(self):
            return AnalysisModel("threshold", (1.0,))

    cfg = ebenv.preset("two_loops_no_retx")
    assert analyze(cfg, trigger=Custom()).reliability == analyze(cfg, trigger=Threshold(1.0)).reliability


def test_duck_typed_trigger_is_deprecated():
    duck = type("Duck", (), {"delta": 1.0})()
    with pytest.warns(DeprecationWarning, match="Threshold"):
        analyze(ebenv.preset("two_loops_no_retx"), trigger=duck)


def test_binomial_pmf_matches_scipy():
    from scipy.stats import binom

    from ebenv.analysis.contention import _binom

    for n in (0, 1, 2, 7, 50, 400):
        for p in (0.0, 1e-12, 0.01, 0.3171, 0.5, 0.99, 1.0):
            np.testing.assert_allclose(_binom(n, p), binom.pmf(np.arange(n + 1), n, p), rtol=0, atol=1e-13)
    assert _binom(-1, 0.5).size == 0


def test_analysis_uses_no_private_scipy_names():
    import pathlib

    root = pathlib.Path(ebenv.__file__).parent / "analysis"
    for path in root.rglob("*.py"):
        text = path.read_text()
        assert "scipy.special._" not in text and "scipy.sparse._" not in text, path
