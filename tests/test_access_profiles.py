"""Per-attempt persistence profiles of learned access (``persistence_levels`` as profiles).

An action ``a >= 1`` may choose a *profile*: one transmit probability per attempt of the period
(e.g. "contend with 0.4 from attempt 3 on"), instead of one persistence for all ``R`` attempts.
These tests check the validation, what a profile does on the channel, that constant profiles
are the scalar levels bit for bit, the framework conformance checks, and that profiles survive
a PPO training, its metadata and a reload.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from pettingzoo.test import parallel_api_test

import ebenv
from ebenv.envs.base import ActionMap, check_persistence_levels, is_profile_set, levels_to_json, start_slot_profiles
from ebenv.errors import InvalidInputError

#: four profiles on an R = 5 network: urgent (all attempts), late, one slot only, rising
PROFILES = ((0.4,) * 5, (0.0, 0.0, 0.4, 0.4, 0.4), (0.0, 0.0, 1.0, 0.0, 0.0), (0.1, 0.1, 0.2, 0.4, 0.8))
P = {"action_mode": "persistence", "persistence_levels": PROFILES}


# ------------------------------------------------------------------------------ validation


def test_scalar_levels_are_unchanged_and_profiles_are_tuples():
    assert check_persistence_levels([0.1, 0.2]) == (0.1, 0.2)
    assert check_persistence_levels([0.1, 0.2], R=5) == (0.1, 0.2)  # R is not needed by scalars
    assert not is_profile_set(check_persistence_levels([0.1, 0.2]))
    mixed = check_persistence_levels([(0, 0, 1), 0.5, np.array([0.1, 0.2, 0.3])])
    assert mixed == ((0.0, 0.0, 1.0), (0.5, 0.5, 0.5), (0.1, 0.2, 0.3))  # R from the first profile
    assert is_profile_set(mixed) and all(type(q) is float for p in mixed for q in p)
    assert levels_to_json(mixed) == [[0.0, 0.0, 1.0], [0.5, 0.5, 0.5], [0.1, 0.2, 0.3]]
    assert check_persistence_levels(np.array([[0.2, 0.0], [0.0, 0.2]])) == ((0.2, 0.0), (0.0, 0.2))
    assert check_persistence_levels([(0.0, 0.5), (0.5, 0.0)]) == ((0.0, 0.5), (0.5, 0.0))  # order free


@pytest.mark.parametrize(
    ("levels", "R", "words"),
    [
        ([(0.1, 0.2)], 5, r"persistence_levels\[0\] must be a profile of R = 5"),
        ([(0.1,) * 5, (0.2,) * 4], None, r"persistence_levels\[1\] must be a profile of R = 5"),
        ([(0.1, 0.2, 1.5)], None, r"persistence_levels\[0\]\[2\] must be a probability in \[0, 1\]"),
        ([(0.1, float("nan"))], None, r"persistence_levels\[0\]\[1\] must be a probability"),
        ([(0.1, "x")], None, r"persistence_levels\[0\]\[1\] must be a probability"),
        ([0.2, (0.0, 0.0)], None, r"persistence_levels\[1\] must have a probability > 0"),
        ([(0.2, 0.2), 0.0], None, r"persistence_levels\[1\] must be a number in \(0, 1\] or a profile"),
        ([(0.2, 0.2), True], None, r"persistence_levels\[1\] must be a number"),
        ([(0.2, 0.2), 0.2], None, r"persistence_levels\[1\] repeats persistence_levels\[0\]"),
        ("0.2", None, "persistence_levels must be a sequence"),
    ],
)
def test_bad_profiles_are_named(levels, R, words):
    with pytest.raises(InvalidInputError, match=words):
        check_persistence_levels(levels, R)


def test_profiles_are_checked_against_the_network():
    with pytest.raises(InvalidInputError, match=r"persistence_levels\[0\] must be a profile of R = 5"):
        ebenv.parallel_env("paper_network", action_mode="persistence", persistence_levels=[(0.5, 0.5)])
    with pytest.raises(InvalidInputError, match=r"R = 2 .* got 5"):
        ebenv.SingleLoopEnv("async_five_loops", **P)
    # event mode ignores the levels, as it does for scalar levels (but still checks them)
    assert ebenv.parallel_env("paper_network", persistence_levels=PROFILES).persistence_levels == ()


def test_start_slot_profiles():
    assert start_slot_profiles([0.2, 0.5], 3) == (
        (0.2, 0.2, 0.2),
        (0.0, 0.2, 0.2),
        (0.0, 0.0, 0.2),
        (0.5, 0.5, 0.5),
        (0.0, 0.5, 0.5),
        (0.0, 0.0, 0.5),
    )
    assert start_slot_profiles([0.4], 5, starts=[1, 3]) == ((0.4,) * 5, (0.0, 0.0, 0.4, 0.4, 0.4))
    assert check_persistence_levels(start_slot_profiles([0.1, 0.2, 0.4, 0.8], 5), R=5)  # 20 distinct profiles
    for kwargs, words in [
        ({"levels": [0.2], "R": 5, "starts": [0]}, r"starts\[0\] must be an integer >= 1 and <= 5"),
        ({"levels": [0.2], "R": 5, "starts": [6]}, r"starts\[0\] must be an integer >= 1 and <= 5"),
        ({"levels": [0.2], "R": 5, "starts": [3, 1]}, "starts must be strictly increasing"),
        ({"levels": [0.2], "R": 5, "starts": []}, "starts must hold at least one"),
        ({"levels": [0.2], "R": 0}, "R must be an integer >= 1"),
        ({"levels": [(0.2, 0.2)], "R": 2}, "levels must be numbers"),
        ({"levels": [0.4, 0.2], "R": 2}, "strictly increasing"),
    ]:
        with pytest.raises(InvalidInputError, match=words):
            start_slot_profiles(**kwargs)


def test_action_map_table():
    am = ActionMap("persistence", PROFILES, R=5)
    assert am.profiled and am.n == 5 and am.space() == gym.spaces.Discrete(5)
    assert am.table.shape == (5, 5) and am.table.dtype == np.float32
    np.testing.assert_array_equal(am.table[0], 0.0)
    np.testing.assert_array_equal(am.table[1:], np.float32(PROFILES))
    actions = np.array([[0, 3], [4, 1]])
    assert am.decisions(actions).shape == (2, 2, 5)
    np.testing.assert_allclose(am.persistence(actions), [[0.0, 0.2], [0.32, 0.4]])  # the profiles' means
    scalar = ActionMap("persistence", (0.1, 0.2), R=5)
    assert not scalar.profiled and scalar.table.shape == (3,) and scalar.decisions(actions[:1, :1]).shape == (1, 1)


# ------------------------------------------------------------------------------ what a profile does


def test_a_one_slot_profile_delivers_in_that_slot():
    env = ebenv.parallel_env("paper_network", max_cycles=10, **P)
    env.reset(seed=0)
    for _ in range(10):  # alone with (0, 0, 1, 0, 0): one attempt, in slot 3, delivered
        _, _, _, _, infos = env.step({"loop_4": 3})
        i = infos["loop_4"]
        assert i["event"] and i["delivered"] and i["delivery_slot"] == 3 and i["attempts"] == 1
        assert i["persistence"] == pytest.approx(0.2)  # the profile's mean over the 5 attempts
        assert all(infos[a]["attempts"] == 0 for a in env.possible_agents if a != "loop_4")
    env.reset(seed=0)
    _, _, _, _, infos = env.step({"loop_0": 3, "loop_1": 3})  # both in slot 3: they collide, then stop
    for a in ("loop_0", "loop_1"):
        assert not infos[a]["delivered"] and infos[a]["attempts"] == infos[a]["collisions"] == 1
    # a certain slot-1 profile and the slot-3 one use different slots: both delivered
    env = ebenv.parallel_env(
        "paper_network",
        max_cycles=10,
        action_mode="persistence",
        persistence_levels=[(1.0, 0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0, 0.0)],
    )
    env.reset(seed=0)
    _, _, _, _, infos = env.step({"loop_0": 1, "loop_1": 2})
    assert [infos[a]["delivery_slot"] for a in ("loop_0", "loop_1")] == [1, 3]


def _rollout(seed, config="paper_network", steps=80, **kwargs):
    """Observations and (reward, delivery slot) of a PettingZoo run with seeded random actions."""
    env = ebenv.parallel_env(config, max_cycles=steps, action_mode="persistence", **kwargs)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    trace, out = [np.stack([obs[a] for a in env.possible_agents])], []
    while env.agents:
        raw = rng.integers(0, 1 + len(env.persistence_levels), env.config.M)
        obs, rew, _, _, infos = env.step({a: int(raw[j]) for j, a in enumerate(env.agents)})
        trace.append(np.stack([obs[a] for a in env.possible_agents]))
        out.append([(rew[a], infos[a]["delivery_slot"]) for a in env.possible_agents])
    return np.stack(trace), np.array(out)


@pytest.mark.parametrize("config", ["paper_network", "async_five_loops"])
def test_determinism_and_constant_profiles_are_the_scalar_levels(config):
    """Bit-exact: the same seed gives the same run, another seed another; constant profiles
    ``(p,) * R`` are the scalar levels ``p``, bit for bit (the engine draws the same numbers)."""
    R = ebenv.preset(config).channel.R
    rising = tuple(np.linspace(0.2, 0.8, R))
    a = _rollout(0, config, persistence_levels=[0.1, rising])
    b = _rollout(0, config, persistence_levels=[0.1, rising])
    assert a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes()
    assert not np.array_equal(a[0], _rollout(1, config, persistence_levels=[0.1, rising])[0])
    scalar = _rollout(0, config, persistence_levels=[0.1, 0.3])
    constant = _rollout(0, config, persistence_levels=[(0.1,) * R, (0.3,) * R])
    assert scalar[0].tobytes() == constant[0].tobytes() and scalar[1].tobytes() == constant[1].tobytes()


# ------------------------------------------------------------------------------ conformance


def test_framework_checks_with_profiles():
    parallel_api_test(ebenv.parallel_env(max_cycles=60, **P), num_cycles=60)
    gym_check_env(gym.make(ebenv.ENV_ID, max_cycles=50, **P).unwrapped, skip_render_check=False)
    async_profiles = {"action_mode": "persistence", "persistence_levels": [(0.0, 1.0), 0.5]}
    gym_check_env(gym.make(ebenv.ENV_ID, config="async_five_loops", loop=2, max_cycles=30, **async_profiles).unwrapped)
    venv = gym.make_vec(ebenv.ENV_ID, num_envs=3, max_cycles=20, **P)
    venv.reset(seed=1)
    _, rew, _, _, infos = venv.step(np.array([3, 0, 1]))
    assert rew.shape == (3,)
    np.testing.assert_allclose(infos["persistence"], [0.2, 0.0, 0.4])
    venv.close()


def test_sb3_vec_env_is_the_parallel_env_with_profiles():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    from ebenv.envs.vec import NetworkVecEnv

    sb3_check_env(ebenv.SingleLoopEnv(max_cycles=50, **P), warn=False)
    par = ebenv.parallel_env("paper_network", max_cycles=20, **P)
    vec = NetworkVecEnv("paper_network", n_networks=1, max_cycles=20, **P)
    obs_p, _ = par.reset(seed=5)
    vec.seed(5)
    obs_v = vec.reset()
    rng = np.random.default_rng(2)
    for _ in range(20):
        assert obs_v.tobytes() == np.stack([obs_p[a] for a in par.possible_agents]).tobytes()
        actions = rng.integers(0, 1 + len(PROFILES), par.config.M)
        obs_p, rew_p, *_ = par.step({a: int(actions[j]) for j, a in enumerate(par.possible_agents)})
        vec.step_async(actions)
        obs_v, rew_v, _, _ = vec.step_wait()
        np.testing.assert_array_equal(rew_v, np.float32([rew_p[a] for a in par.possible_agents]))


# ------------------------------------------------------------------------------ PPO round trip


def test_ppo_profiles_round_trip_through_the_metadata(tmp_path):
    """A short PPO run with start-slot profiles records them as JSON lists; the model reloads as
    a LearnedAccess returning (N, M, R) probabilities, runs in simulate (deterministically), and
    works as the other loops of a single-loop env."""
    pytest.importorskip("stable_baselines3")
    from agents.policy import LearnedAccess, ModelMismatchError
    from agents.ppo import TrainSettings, load_trigger, train

    config = "two_loops_unsaturated"
    profiles = start_slot_profiles([0.3, 0.9], 5, starts=[1, 3])
    path = train(
        config,
        total_steps=2048,
        out_dir=tmp_path,
        n_networks=4,
        max_cycles=64,
        ppo={"n_steps": 128, "batch_size": 256, "n_epochs": 1},
        progress=False,
        tensorboard=False,
        seed=0,
        action_mode="persistence",
        persistence_levels=profiles,
    )
    trig = load_trigger(path)
    assert isinstance(trig, LearnedAccess) and trig.levels == profiles and trig.table.shape == (5, 5)
    assert trig.metadata["action"] == {"mode": "persistence", "levels": [list(p) for p in profiles]}
    env = ebenv.parallel_env(config, action_mode="persistence", persistence_levels=profiles)
    obs = env.engine.observation()
    decisions = trig(obs)
    assert decisions.shape == (1, 2, 5)
    np.testing.assert_array_equal(decisions, trig.table[trig.action_probabilities(obs.array).argmax(-1)])
    kw = {"n_networks": 8, "n_periods": 200, "seed": 3}
    net = ebenv.preset(config)
    first, again = ebenv.simulate(net, trig, **kw), ebenv.simulate(net, load_trigger(path), **kw)
    assert first.lqg_cost == again.lqg_cost and np.isfinite(first.lqg_cost)
    single = ebenv.SingleLoopEnv(
        config, others=trig, max_cycles=10, action_mode="persistence", persistence_levels=profiles
    )
    single.reset(seed=0)
    assert np.isfinite(single.step(2)[1])
    scalar = TrainSettings(action_mode="persistence", persistence_levels=[0.3, 0.9], total_steps=4096)
    with pytest.raises(ModelMismatchError, match=r"persistence_levels \[\[0.3, 0.3"):
        train(config, out_dir=tmp_path / "resume", resume=path, settings=scalar)
    with pytest.raises(InvalidInputError, match=r"persistence_levels\[1\] must be a profile of R = 2"):
        TrainSettings(action_mode="persistence", persistence_levels=[(0.5, 0.5), (0.1,) * 5])


def test_cli_start_slot_profiles(tmp_path, capsys):
    """``--persistence-levels 0.3,0.9@from=1,3`` trains on the four start-slot profiles."""
    pytest.importorskip("stable_baselines3")
    import json

    from ebenv.cli import main

    args = ["train", "--preset", "two_loops_unsaturated", "--action-mode", "persistence", "--steps", "256"]
    code = main(
        [
            *args,
            "--persistence-levels",
            "0.3,0.9@from=1,3",
            "--networks",
            "2",
            "--max-cycles",
            "16",
            "--out",
            str(tmp_path),
            "--json",
        ]
    )
    assert code == 0
    model = json.loads(capsys.readouterr().out)["model"]
    meta = json.loads((tmp_path / "model.ebenv.json").read_text())
    assert meta["action"]["levels"] == [[0.3] * 5, [0.0, 0.0, 0.3, 0.3, 0.3], [0.9] * 5, [0.0, 0.0, 0.9, 0.9, 0.9]]
    assert main(["evaluate", "--model", model, "--networks", "2", "--periods", "20", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["lqg_cost"] > 0
    for bad, words in [("0.3@later", "after '@' expected 'from'"), ("0.3@from=0", "increasing integers >= 1")]:
        with pytest.raises(SystemExit):
            main(["train", "--persistence-levels", bad, "--out", str(tmp_path / "bad")])
        assert words in capsys.readouterr().err
