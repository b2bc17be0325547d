"""The batched engine: exact small cases, memory-limited predictor, determinism, async timeline."""

import numpy as np
import pytest

import ebenv
from ebenv import ChannelConfig, LoopConfig, NetworkConfig, NetworkEngine, simulate
from ebenv.triggers import Always, EventProbability, Never, Threshold


def scalar_net(M=1, R=1, p_alpha=1.0, memory=None, **channel):
    loop = LoopConfig(A=1.0, B=1.0, W=1.0, X0=1.0, Q1=1.0, Q2=0.0)
    return NetworkConfig((loop,) * M, ChannelConfig(R=R, p_alpha=p_alpha, **channel), memory=memory, horizon=100)


def test_single_loop_always_delivered_is_deadbeat():
    # one loop, p_alpha = 1: every sample is delivered; with L = 1, x_{k+1} = w_k, so the cost is E[w^2] = 1
    res = simulate(scalar_net(), Always(), n_networks=64, n_periods=2000, seed=0)
    assert res.reliability == 1.0 and res.event_rate == 1.0
    assert res.busy_prob[0] == 0.0
    assert abs(res.lqg_cost - 1.0) < 3 * res.ci["lqg_cost"] + 1e-9
    assert res.delay_pmf[0] == 1.0 and res.mean_delay == 0.0


def test_packet_loss_is_independent():
    res = simulate(scalar_net(p_loss=0.3), Always(), n_networks=64, n_periods=2000, seed=1)
    assert abs(res.reliability - 0.7) < 3 * res.ci["reliability"]
    # with R = 3 slots a lost packet is retried: P(delivered) = 1 - 0.3^3
    res = simulate(scalar_net(R=3, p_loss=0.3), Always(), n_networks=64, n_periods=2000, seed=1)
    assert abs(res.reliability - (1 - 0.3**3)) < 3 * res.ci["reliability"]


def test_never_transmits():
    res = simulate(scalar_net(M=3, R=2, p_alpha=0.5), Never(), n_networks=8, n_periods=200, seed=0)
    assert res.reliability == 0.0 and res.event_rate == 0.0
    seen = ~np.isnan(res.event_prob)  # memory indices never visited after burn-in are NaN
    assert seen.any() and np.all(res.event_prob[seen] == 0.0)


def test_two_loops_one_slot_collide_with_certainty():
    res = simulate(scalar_net(M=2, R=1, p_alpha=1.0), Always(), n_networks=8, n_periods=200, seed=0)
    assert res.reliability == 0.0 and res.busy_prob[0] == 1.0


def test_two_loops_persistence_one_half_matches_closed_form():
    # Always, R = 1, p_alpha = 1/2: a loop is delivered when it transmits and the other does not: 1/4
    res = simulate(scalar_net(M=2, R=1, p_alpha=0.5), Always(), n_networks=128, n_periods=2000, seed=3)
    assert abs(res.reliability - 0.25) < 3 * res.ci["reliability"]
    assert abs(res.busy_prob[0] - 0.5) < 3 * res.ci["busy_prob"][0]


@pytest.mark.parametrize("memory", [1, 2, 3, None])
def test_scheduler_input_is_the_memory_limited_prediction_error(memory):
    """Rebuild x_k - xhat_{F,k} from the noises and deliveries, for a plant with A != 1."""
    loop = LoopConfig(A=0.8, B=0.5, W=2.0, X0=1.0, Q1=1.0, Q2=0.1)
    cfg = NetworkConfig((loop,) * 3, ChannelConfig(R=1, p_alpha=0.6), memory=memory, horizon=100)
    eng = NetworkEngine(cfg, 2, seed=5)
    noises = [eng.x.copy()]  # x_0 plays the role of w_{-1}
    delays = [np.zeros((3, 2), dtype=int)]
    for _ in range(30):
        obs = eng.observation()
        d = delays[-1]
        expected = np.zeros((3, 2, 1))
        for j in range(3):
            for n in range(2):
                terms = d[j, n] + 1 if memory is None else min(d[j, n] + 1, memory)
                expected[j, n] = sum(0.8**i * noises[-1 - i][j, n] for i in range(terms))
        np.testing.assert_allclose(obs.pred_error.transpose(1, 0, 2), expected, rtol=1e-9, atol=1e-12)
        res = eng.step(np.ones((2, 3), dtype=bool))
        noises.append(eng.w.copy())
        delays.append(np.where(res.delivered.T, 0, d + 1))


def test_vector_and_heterogeneous_loops_run():
    loops = (
        LoopConfig(A=[[1.0, 0.1], [0.0, 0.9]], B=[[0.0], [1.0]], W=np.eye(2) * 0.5, X0=np.eye(2), Q1=np.eye(2), Q2=0.1),
        LoopConfig(A=1.1, B=1.0, W=1.0, X0=1.0, Q1=1.0, Q2=0.5),
    )
    cfg = NetworkConfig(loops, ChannelConfig(R=3, p_alpha=0.5), memory=2, horizon=50)
    res = simulate(cfg, Threshold(0.5), n_networks=32, n_periods=500, seed=0)
    assert np.all(np.isfinite(res.lqg_cost_per_loop)) and 0 < res.reliability < 1
    eng = NetworkEngine(cfg, 4, seed=0)
    obs = eng.observation()
    assert obs.array.shape == (4, 2, 2 * 2 + 3)
    assert np.all(obs.pred_error[:, 1, 1] == 0.0)  # padding of the scalar loop stays zero
    for _ in range(20):
        eng.step(Threshold(0.5))
    assert np.all(eng.x[1, :, 1] == 0.0)


def test_same_seed_same_result_different_seed_differs():
    cfg = ebenv.preset("paper_network")
    a = simulate(cfg, EventProbability([0.3, 0.5, 0.6, 0.7]), n_networks=4, n_periods=300, seed=11)
    b = simulate(cfg, EventProbability([0.3, 0.5, 0.6, 0.7]), n_networks=4, n_periods=300, seed=11)
    c = simulate(cfg, EventProbability([0.3, 0.5, 0.6, 0.7]), n_networks=4, n_periods=300, seed=12)
    assert a.to_dict() | {"trigger": ""} == b.to_dict() | {"trigger": ""}
    assert a.reliability != c.reliability


@pytest.mark.parametrize("offset", [0, 1, 2])
def test_async_with_equal_offsets_behaves_like_synchronous(offset):
    """All loops on one offset share every slot, whether or not their attempts spill over."""
    sync = scalar_net(M=4, R=2, p_alpha=0.4, memory=2)
    asyn = scalar_net(M=4, R=2, p_alpha=0.4, memory=2, T=3, offsets=(offset,) * 4)
    a = simulate(sync, Threshold(1.0), n_networks=128, n_periods=1500, seed=0)
    b = simulate(asyn, Threshold(1.0), n_networks=128, n_periods=1500, seed=1)
    tol = 3 * np.hypot(a.ci["reliability"], b.ci["reliability"])
    assert abs(a.reliability - b.reliability) < tol
    np.testing.assert_array_less(np.abs(a.busy_prob - b.busy_prob), 3 * np.hypot(a.ci["busy_prob"], b.ci["busy_prob"]))


def test_async_disjoint_offsets_never_collide():
    cfg = scalar_net(M=3, R=1, p_alpha=1.0, T=3, offsets=(0, 1, 2))
    res = simulate(cfg, Always(), n_networks=8, n_periods=300, seed=0)
    assert res.reliability == 1.0 and res.busy_prob[0] == 0.0


def test_async_spilled_attempt_collides_with_next_frame():
    # T = 2, R = 2, p_alpha = 1. Loops 0 and 2 (offset 1) use slots 1 and 2 = slot 0 of the next
    # frame; loop 1 (offset 0) uses slots 0 and 1. From frame 1 on, every slot holds a spilled
    # stage-2 attempt of loops 0 and 2 next to a fresh attempt of loop 1: nobody gets through.
    # Were the spilled attempts lost, loop 1 would be alone in slot 0 of every frame.
    cfg = scalar_net(M=3, R=2, p_alpha=1.0, T=2, offsets=(1, 0, 1))
    res = simulate(cfg, Always(), n_networks=4, n_periods=100, seed=0, burn_in=5)
    assert res.reliability == 0.0 and np.all(res.busy_prob == 1.0)


def test_async_offsets_are_drawn_at_every_reset():
    eng = NetworkEngine(ebenv.preset("async_five_loops"), 256, seed=0)
    first = eng.offsets.copy()
    eng.reset()
    assert not np.array_equal(first, eng.offsets)
    counts = np.bincount(first.ravel(), minlength=3) / first.size
    np.testing.assert_allclose(counts, 1 / 3, atol=0.03)


def test_bad_engine_arguments():
    with pytest.raises(ValueError, match="n_networks"):
        NetworkEngine(ebenv.preset("paper_network"), 0)
    eng = NetworkEngine(ebenv.preset("paper_network"), 2)
    with pytest.raises(ValueError, match=r"shape \(N, M\) = \(2, 10\)"):
        eng.step(np.ones((3, 3), dtype=bool))
    with pytest.raises(ValueError, match="n_periods"):
        simulate(ebenv.preset("paper_network"), Always(), n_periods=0)
