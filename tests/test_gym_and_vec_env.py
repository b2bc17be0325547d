"""The single-loop Gymnasium env and the SB3 VecEnv, with short PPO runs."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import ebenv
from ebenv.triggers import Always

sb3 = pytest.importorskip("stable_baselines3")
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.env_checker import check_env as sb3_check_env  # noqa: E402

from ebenv.envs.vec import NetworkVecEnv  # noqa: E402


def test_gymnasium_check_env():
    env = gym.make(ebenv.ENV_ID, max_cycles=50)
    gym_check_env(env.unwrapped, skip_render_check=False)


def test_sb3_check_env():
    sb3_check_env(ebenv.SingleLoopEnv(max_cycles=50), warn=False)
    sb3_check_env(ebenv.SingleLoopEnv("async_five_loops", loop=4, others=Always(), max_cycles=50), warn=False)


def test_single_loop_env_truncates_and_validates():
    env = ebenv.SingleLoopEnv(max_cycles=3)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(2)
    results = [env.step(1) for _ in range(3)]
    assert [r[3] for r in results] == [False, False, True]
    assert results[0][4]["closed"] and set(results[0][4]) >= {"event", "delivered", "cost"}
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    with pytest.raises(ValueError, match="loop"):
        ebenv.SingleLoopEnv(loop=10)


def test_vec_env_truncation_infos_and_layout():
    vec = NetworkVecEnv("paper_network", n_networks=3, seed=0, max_cycles=4, info_keys=("delivered", "cost"))
    obs = vec.reset()
    assert obs.shape == (30, 5) and vec.num_envs == 30
    for t in range(4):
        obs2, rew, dones, infos = vec.step(np.ones(30, dtype=int))
        assert rew.shape == (30,) and rew.dtype == np.float32
        if t < 3:
            assert not dones.any() and "terminal_observation" not in infos[0]
    assert dones.all()
    for i in range(30):
        assert infos[i]["TimeLimit.truncated"] is True
        assert infos[i]["terminal_observation"].shape == (5,)
        assert infos[i]["cost"] == pytest.approx(-rew[i])
    # env i is loop i % M of network i // M
    res = vec.last_result
    assert infos[13]["delivered"] == bool(res.delivered[1, 3])
    # the observation after the auto-reset is a fresh episode: delay 0, no outcome yet
    assert np.all(obs2[:, 2] == 0.0) and np.all(obs2[:, 3] == 0.0)


def test_vec_env_seeding_is_deterministic():
    def run(seed):
        vec = NetworkVecEnv("paper_network", n_networks=2, seed=seed)
        vec.seed(seed)
        out = [vec.reset()]
        for _ in range(20):
            out.append(vec.step(np.ones(20, dtype=int))[0])
        return np.stack(out)

    assert np.array_equal(run(1), run(1)) and not np.array_equal(run(1), run(2))


def test_ppo_trains_a_few_thousand_steps_on_the_vec_env():
    vec = NetworkVecEnv("paper_network", n_networks=8, seed=0, max_cycles=64)
    model = PPO("MlpPolicy", vec, n_steps=32, batch_size=256, n_epochs=2, seed=0, device="cpu")
    model.learn(total_timesteps=4000)
    assert model.num_timesteps >= 4000
    action, _ = model.predict(vec.reset(), deterministic=True)
    assert action.shape == (80,) and set(np.unique(action)) <= {0, 1}


def test_registration_leaves_the_episode_length_to_the_env():
    assert gym.spec(ebenv.ENV_ID).max_episode_steps is None  # no TimeLimit cutting long horizons
    env = gym.make(ebenv.ENV_ID, max_cycles=5)
    assert not isinstance(env, gym.wrappers.TimeLimit)
    for episode in range(2):  # the env truncates at its horizon, once
        env.reset(seed=episode)
        flags = [env.step(1)[2:4] for _ in range(5)]
        assert flags == [(False, False)] * 4 + [(False, True)]
    limited = gym.make(ebenv.ENV_ID, max_cycles=50, max_episode_steps=3)  # an explicit limit still applies
    assert isinstance(limited, gym.wrappers.TimeLimit) and limited.spec.max_episode_steps == 3


def test_vec_env_attribute_methods_honour_indices():
    vec = NetworkVecEnv("paper_network", n_networks=2, seed=0)
    assert vec.get_attr("tx_cost") == [0.0] * 20
    assert vec.get_attr("tx_cost", indices=3) == [0.0] and vec.get_attr("M", indices=[0, 19]) == [10, 10]
    vec.set_attr("tx_cost", 0.5)
    vec.set_attr("tx_cost", 0.25, indices=range(20))
    vec.set_attr("tx_cost", 0.25, indices=list(range(19, -1, -1)))
    assert vec.tx_cost == 0.25
    with pytest.raises(ValueError, match="every environment"):
        vec.set_attr("tx_cost", 1.0, indices=[0, 1])
    with pytest.raises(ValueError, match="every environment"):
        vec.set_attr("tx_cost", 1.0, indices=0)
    assert vec.tx_cost == 0.25
    with pytest.raises(IndexError, match="out of range"):
        vec.get_attr("tx_cost", indices=[20])
    assert vec.env_is_wrapped(gym.Wrapper, indices=[1, 2]) == [False, False]
    assert vec.env_method("get_attr", "M", indices=[4, 5]) == [[10] * 20] * 2  # one call per index
    assert list(vec._get_indices(None)) == list(range(20))  # SB3's helper is the one used
