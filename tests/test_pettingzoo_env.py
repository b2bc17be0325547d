"""PettingZoo API conformance, determinism, rendering and options of the network environment."""

import numpy as np
import pytest
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, parallel_seed_test, render_test

import ebenv
import ebenv.envs.parallel as module


def test_parallel_api():
    parallel_api_test(ebenv.parallel_env(), num_cycles=300)
    parallel_api_test(ebenv.parallel_env("async_five_loops", reward="team", tx_cost=0.5), num_cycles=300)


def test_aec_api():
    api_test(ebenv.env(), num_cycles=200)


def test_parallel_seed():
    parallel_seed_test(lambda: ebenv.parallel_env(), num_cycles=200)


def test_max_cycles():
    max_cycles_test(module)


def test_render_modes():
    render_test(lambda render_mode=None: ebenv.env(render_mode=render_mode))
    env = ebenv.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(5):
        env.step({a: 1 for a in env.agents})
    img = env.render()
    assert img.dtype == np.uint8 and img.shape[2] == 3 and img.shape[0] == 10 * 8
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 3  # more than background and grid
    env = ebenv.parallel_env(render_mode="ansi")
    env.reset(seed=0)
    env.step({a: 1 for a in env.agents})
    line = env.render()
    assert line.startswith("k=     0 |") and "delivered" in line


def rollout(seed, steps, config="paper_network"):
    env = ebenv.parallel_env(config, max_cycles=steps)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    trace = [np.stack([obs[a] for a in env.possible_agents])]
    rewards = []
    while env.agents:
        actions = {a: int(rng.integers(2)) for a in env.agents}
        obs, rew, _, _, infos = env.step(actions)
        trace.append(np.stack([obs[a] for a in env.possible_agents]))
        rewards.append([rew[a] for a in env.possible_agents])
        rewards.append([infos[a]["delivery_slot"] for a in env.possible_agents])
    return np.stack(trace), np.array(rewards)


@pytest.mark.parametrize("config", ["paper_network", "async_five_loops"])
def test_bit_exact_determinism(config):
    for seed in (0, 1, 2):
        obs_a, rew_a = rollout(seed, 400, config)
        obs_b, rew_b = rollout(seed, 400, config)
        assert obs_a.tobytes() == obs_b.tobytes() and rew_a.tobytes() == rew_b.tobytes()
        assert obs_a.shape == (401, ebenv.preset(config).M, 5)
    other, _ = rollout(3, 400, config)
    assert not np.array_equal(obs_a[0], other[0])  # reset observations differ too
    assert not np.array_equal(obs_a, other)


def test_rewards_infos_and_options():
    env = ebenv.parallel_env(tx_cost=2.0)
    env.reset(seed=0)
    _, rew, term, trunc, infos = env.step({a: 1 for a in env.agents})
    for a in env.possible_agents:
        assert rew[a] == pytest.approx(-infos[a]["cost"] - 2.0)
        assert set(infos[a]) == {
            "closed",
            "event",
            "delivered",
            "attempts",
            "delivery_slot",
            "collisions",
            "cost",
            "diverged",
            "loop_diverged",
        }
        assert infos[a]["event"] and not term[a] and not trunc[a]
        assert infos[a]["delivered"] == (infos[a]["delivery_slot"] > 0)
    env = ebenv.parallel_env(reward="team")
    env.reset(seed=0)
    _, rew, _, _, infos = env.step({a: 0 for a in env.agents})
    mean = -np.mean([infos[a]["cost"] for a in env.possible_agents])
    assert all(r == pytest.approx(mean) for r in rew.values())
    assert env.observation_space("loop_0") is env.observation_space("loop_0")


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"reward": "selfish"}, "reward"),
        ({"tx_cost": -1.0}, "tx_cost"),
        ({"render_mode": "video"}, "render_mode"),
        ({"config": "nope"}, "unknown preset"),
        ({"max_cycles": 0}, "horizon"),
    ],
)
def test_bad_options(kwargs, word):
    with pytest.raises(ValueError, match=word):
        ebenv.parallel_env(**kwargs)


def test_unknown_agent_bad_action_and_step_after_end():
    env = ebenv.parallel_env(max_cycles=1)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="must be 0 or 1"):
        env.step({"loop_0": 2})
    with pytest.raises(ValueError, match="unknown agent"):
        env.step({"loop_99": 1})
    env.step({})
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_state_space_matches_state():
    from pettingzoo.test import state_test

    state_test(ebenv.env(), ebenv.parallel_env(), num_cycles=20)
    for config in ("paper_network", "async_five_loops"):
        env = ebenv.parallel_env(config, max_cycles=30)
        env.reset(seed=0)
        M, n = env.config.M, env.config.n_max
        assert env.state_space.shape == (M * (2 * n + 1),) and env.state_space.dtype == np.float32
        while env.agents:
            state = env.state()
            assert env.state_space.contains(state)
            assert state[2 * M * n :].tolist() == env.engine.state_views()["delay"][0].tolist()
            env.step({a: 1 for a in env.agents})
        assert ebenv.env(config).unwrapped.state_space == env.state_space  # the AEC form has it too


def test_parallel_env_and_single_env_share_one_base():
    from ebenv.envs.base import EngineAdapter, loop_info, loop_infos
    from ebenv.envs.checks import INFO_KEYS

    for face in (ebenv.parallel_env(), ebenv.SingleLoopEnv()):
        assert isinstance(face, EngineAdapter)
    env = ebenv.parallel_env()
    env.reset(seed=0)
    env.step({a: 1 for a in env.agents})
    res = env.engine.step(np.ones((1, 10), dtype=bool))
    assert all(tuple(info) == INFO_KEYS for info in loop_infos(res))
    assert [loop_info(res, 0, j) for j in range(10)] == loop_infos(res)
    for env in (ebenv.parallel_env("async_five_loops"), ebenv.SingleLoopEnv("async_five_loops")):
        env.reset(seed=0)
        res = env.engine.step(np.ones((1, 5), dtype=bool))  # the first frame: spilling loops not closed
        assert [loop_info(res, 0, j) for j in range(5)] == loop_infos(res)
        assert not all(info["closed"] for info in loop_infos(res))
