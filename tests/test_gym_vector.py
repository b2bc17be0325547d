"""The Gymnasium vector entry point of ebenv/EventLoop-v0: one batched engine as a VectorEnv.

Gymnasium has no checker for vector envs, so the contract is tested directly: spaces, shapes
and dtypes against ``SyncVectorEnv`` of the single env, bit-exact agreement with
``SingleLoopEnv`` for one sub-environment (across autoresets), seeding, next-step autoreset,
divergence, validation and close.
"""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, VectorEnv

import ebenv
from ebenv import ChannelConfig, LoopConfig, NetworkConfig
from ebenv.envs.checks import STEP_KEYS
from ebenv.envs.vector import EventLoopVectorEnv
from ebenv.triggers import EventProbability, Never, Periodic

UNSTABLE = LoopConfig(A=1.5, B=1.0, W=1.0, X0=1.0, Q1=1.0, Q2=0.0)
STABLE = LoopConfig(A=0.5, B=1.0, W=1.0, X0=1.0, Q1=1.0, Q2=0.0)


def net(loops, horizon=100):
    return NetworkConfig(tuple(loops), ChannelConfig(R=2, p_alpha=0.5), memory=3, horizon=horizon)


def make(num_envs=3, **kwargs):
    return gym.make_vec(ebenv.ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)


def test_make_vec_builds_the_batched_env_with_the_registered_limits():
    spec = gym.spec(ebenv.ENV_ID)
    assert spec.max_episode_steps is None  # the episode is the env's horizon
    assert spec.vector_entry_point == "ebenv.envs.vector:EventLoopVectorEnv"
    env = make(4)
    assert isinstance(env, VectorEnv) and type(env) is EventLoopVectorEnv
    assert env.num_envs == 4 and env.engine.N == 4 and env.horizon == ebenv.preset("paper_network").horizon
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert env.spec.id == ebenv.ENV_ID
    assert type(gym.make_vec(ebenv.ENV_ID, num_envs=2)) is EventLoopVectorEnv  # the default mode
    assert make(2, max_cycles=5).horizon == 5
    assert make(2, max_cycles=50, max_episode_steps=7).horizon == 7  # as TimeLimit(7) on the single env
    assert make(2, max_cycles=5, max_episode_steps=-1).horizon == 5


def test_spaces_and_info_layout_match_sync_vector_env():
    vec = make(3, config="async_five_loops", loop=2, max_cycles=4)
    sync = gym.make_vec(ebenv.ENV_ID, num_envs=3, vectorization_mode="sync", config="async_five_loops", loop=2)
    single = ebenv.SingleLoopEnv("async_five_loops", loop=2)
    assert vec.single_observation_space == single.observation_space == sync.single_observation_space
    assert vec.single_action_space == single.action_space == sync.single_action_space
    assert vec.observation_space == sync.observation_space and vec.action_space == sync.action_space
    for (obs, info), (obs_s, info_s) in [(vec.reset(seed=0), sync.reset(seed=0))]:
        assert obs.shape == obs_s.shape == (3, 5) and obs.dtype == obs_s.dtype == np.float32
        assert vec.observation_space.contains(obs)
        assert {k: v.dtype for k, v in info.items()} == {k: v.dtype for k, v in info_s.items()}
    actions = np.array([1, 0, 1])
    obs, rew, term, trunc, info = vec.step(actions)
    obs_s, rew_s, term_s, trunc_s, info_s = sync.step(actions)
    for a, b in ((obs, obs_s), (rew, rew_s), (term, term_s), (trunc, trunc_s)):
        assert a.shape == b.shape and a.dtype == b.dtype
    assert {k: (v.dtype, v.shape) for k, v in info.items()} == {k: (v.dtype, v.shape) for k, v in info_s.items()}
    assert set(info) == set(STEP_KEYS) | {f"_{k}" for k in STEP_KEYS}
    assert all(info[f"_{k}"].all() for k in STEP_KEYS)
    assert info["event"].tolist() == [True, False, True]
    vec.close()
    sync.close()


@pytest.mark.parametrize(
    ("config", "others"),
    [("paper_network", None), ("async_five_loops", EventProbability(0.4)), ("paper_network", Periodic(3))],
)
def test_one_sub_env_is_the_single_env_bit_for_bit_across_autoresets(config, others):
    vec = EventLoopVectorEnv(1, config, loop=1, others=others, max_cycles=4, tx_cost=0.5)
    single = ebenv.SingleLoopEnv(config, loop=1, others=others, max_cycles=4, tx_cost=0.5)
    actions = np.random.default_rng(0).integers(0, 2, 15)
    obs_v, _ = vec.reset(seed=7)
    obs_s, _ = single.reset(seed=7)
    assert obs_v[0].tobytes() == obs_s.tobytes()
    ended = False
    for a in actions:
        obs_v, rew_v, term_v, trunc_v, info_v = vec.step(np.array([a]))
        if ended:  # next-step autoreset: the single env is reset by hand
            obs_s, info_s = single.reset()
            rew_s, term_s, trunc_s = 0.0, False, False
        else:
            obs_s, rew_s, term_s, trunc_s, info_s = single.step(int(a))
        assert obs_v[0].tobytes() == obs_s.tobytes() and rew_v[0] == rew_s
        assert (bool(term_v[0]), bool(trunc_v[0])) == (term_s, trunc_s)
        assert {k: info_v[k][0].item() for k in STEP_KEYS} == info_s
        ended = term_s or trunc_s


def test_same_seed_same_batch_and_the_seed_matters():
    def run(seed):
        env = make(3, others=EventProbability(0.5), max_cycles=5)
        out = [env.reset(seed=seed)[0]]
        for t in range(12):
            obs, rew, *_ = env.step(np.array([t % 2, 1, 0]))
            out += [obs, rew[:, None].astype(np.float32)]
        return np.concatenate([o.ravel() for o in out])

    assert run(0).tobytes() == run(0).tobytes()
    assert not np.array_equal(run(0), run(1))
    env = make(2)
    rng = env.np_random
    env.reset(seed=3)
    assert env.np_random is rng is env.engine.rng and env.np_random_seed == 3


def test_next_step_autoreset_after_truncation():
    env = make(3, max_cycles=3, tx_cost=1.0)
    env.reset(seed=0)
    for t in range(3):
        obs, rew, term, trunc, info = env.step(np.ones(3, dtype=int))
        assert not term.any() and trunc.all() == (t == 2)
        assert np.allclose(rew, -info["cost"] - 1.0 * info["event"])  # the reward formula
    obs, rew, term, trunc, info = env.step(np.ones(3, dtype=int))  # the restart step
    assert not term.any() and not trunc.any() and np.all(rew == 0.0)
    assert np.all(obs[:, 2] == 0.0) and np.all(obs[:, 3] == 0.0)  # fresh: delay 0, no outcome
    assert not info["event"].any() and np.all(info["cost"] == 0.0)
    obs, rew, term, trunc, info = env.step(np.ones(3, dtype=int))  # the new episode runs
    assert info["event"].all() and not trunc.any()


def test_divergence_ends_only_that_sub_env_and_it_restarts_next_step():
    env = EventLoopVectorEnv(2, net([UNSTABLE, STABLE], horizon=1000), loop=0, others=Never())
    env.reset(seed=0)
    actions = np.array([0, 1])  # env 0's unstable loop never transmits, env 1's always does
    steps, term = 0, np.zeros(2, dtype=bool)
    while not term.any() and steps < 200:
        obs, rew, term, trunc, info = env.step(actions)
        assert np.isfinite(obs).all() and np.isfinite(rew).all()
        steps += 1
    assert term.tolist() == [True, False] and not trunc.any() and steps < 200
    assert info["diverged"].tolist() == [True, False] and info["_diverged"].all()
    assert info["loop_diverged"].tolist() == [True, False] and info["_loop_diverged"].all()
    obs, rew, term, trunc, info = env.step(actions)
    assert rew[0] == 0.0 and not term.any() and not info["diverged"].any()
    assert obs[0, 2] == 0.0 and not env.engine.diverged[0].any()
    assert info["event"].tolist() == [False, True]  # env 0 restarted, env 1 stepped on
    assert env._steps.tolist() == [0, steps + 1]


def test_gymnasium_vector_wrappers_count_episodes():
    env = gym.wrappers.vector.RecordEpisodeStatistics(make(2, max_cycles=3))
    env.reset(seed=0)
    for _ in range(3):
        *_, info = env.step(np.zeros(2, dtype=int))
    assert info["_episode"].all() and info["episode"]["l"].tolist() == [3, 3]


def test_validation_and_close():
    env = make(2, config="async_five_loops")
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.zeros(2, dtype=int))
    env.reset(seed=0, options={"offsets": [0, 1, 2, 0, 1]})
    assert env.engine.offsets[:, 1].tolist() == [0, 1, 2, 0, 1]
    for bad in (np.array([2, 0]), np.array([0.5, 1.0]), np.zeros(3, dtype=int), ["1", "0"]):
        with pytest.raises(ValueError, match="actions"):
            env.step(bad)
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=[0, 1])
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(seed=0, options={"offset": [0] * 5})
    with pytest.raises(ValueError, match="render_mode"):
        make(2, render_mode="rgb_array")
    for kwargs, word in (
        ({"loop": 10}, "loop"),
        ({"others": 3}, "others"),
        ({"max_episode_steps": 0}, "max_episode_steps"),
        ({"reward": "selfish"}, "reward"),
    ):
        with pytest.raises(ValueError, match=word):
            EventLoopVectorEnv(2, **kwargs)
    with pytest.raises(ValueError, match="num_envs"):
        EventLoopVectorEnv(0)
    env.close()
    assert env.closed
    env.close()  # idempotent
