"""Configuration: validation messages, presets, replace() and TOML round trips."""

import math

import numpy as np
import pytest

import ebenv
from ebenv import ChannelConfig, LoopConfig, NetworkConfig
from ebenv.triggers import EventProbability, Periodic, Threshold


def scalar_loop(**kw):
    base = dict(A=1.0, B=1.0, W=1.0, X0=1.0, Q1=1.0, Q2=0.0)
    return LoopConfig(**(base | kw))


def network(**kw):
    base = dict(loops=(scalar_loop(),) * 3, channel=ChannelConfig(R=2, p_alpha=0.3), memory=2, horizon=10)
    return NetworkConfig(**(base | kw))


@pytest.mark.parametrize(
    ("make", "words"),
    [
        (lambda: ChannelConfig(R=2, p_alpha=1.5), ["p_alpha", "[0, 1]"]),
        (lambda: ChannelConfig(R=2, p_alpha=-0.1), ["p_alpha", "[0, 1]"]),
        (lambda: ChannelConfig(R=2, p_alpha=(0.2, 1.2)), ["p_alpha[1]", "[0, 1]"]),
        (lambda: ChannelConfig(R=2, p_alpha=(0.2, 0.3, 0.4)), ["p_alpha", "R = 2"]),
        (lambda: ChannelConfig(R=2, p_alpha=float("nan")), ["p_alpha", "[0, 1]"]),
        (lambda: ChannelConfig(R=0, p_alpha=0.2), ["R", ">= 1"]),
        (lambda: ChannelConfig(R=300, p_alpha=0.2), ["R", "<= 255"]),
        (lambda: ChannelConfig(R=2.5, p_alpha=0.2), ["R", "integer"]),
        (lambda: ChannelConfig(R=3, p_alpha=0.2, T=2), ["T", ">= 3"]),
        (lambda: ChannelConfig(R=2, p_alpha=0.2, p_loss=2.0), ["p_loss", "[0, 1]"]),
        (lambda: ChannelConfig(R=2, p_alpha=0.2, offsets=(0, 1)), ["offsets", "T"]),
        (lambda: ChannelConfig(R=2, p_alpha=0.2, T=3, offsets=(0, 3)), ["offsets[1]", "T = 3"]),
        (lambda: network(loops=()), ["loops", "M >= 1"]),
        (lambda: network(memory=0), ["memory", ">= 1"]),
        (lambda: network(horizon=0), ["horizon", ">= 1"]),
        (lambda: network(channel=ChannelConfig(R=2, p_alpha=0.2, T=3, offsets=(0, 1))), ["offsets", "M = 3"]),
        (lambda: scalar_loop(A=[[1.0, 2.0, 3.0], [0.0, 1.0, 2.0]]), ["A", "square"]),
        (lambda: scalar_loop(A=np.eye(2), B=[[1.0]]), ["B", "rows"]),
        (lambda: scalar_loop(A=np.eye(2), B=[[1.0], [0.0]], W=np.ones((3, 3))), ["W", "(2, 2)"]),
        (lambda: scalar_loop(W=-1.0), ["W", "positive semidefinite"]),
        (lambda: scalar_loop(A=np.eye(2), B=np.eye(2), W=[[1.0, 0.5], [0.0, 1.0]]), ["W", "symmetric"]),
        (lambda: scalar_loop(X0=float("inf")), ["X0", "finite"]),
        (lambda: scalar_loop(A=float("nan")), ["A", "finite"]),
        (lambda: scalar_loop(Q1=-2.0), ["Q1", "positive semidefinite"]),
        (lambda: Threshold(-1.0), ["delta", ">= 0"]),
        (lambda: Threshold([1.0, -0.5]), ["delta[1]", ">= 0"]),
        (lambda: EventProbability([0.2, 1.1]), ["p[1]", "[0, 1]"]),
        (lambda: Periodic(0), ["period", ">= 1"]),
        (lambda: Periodic(3, phase=3), ["phase", "[0, period = 3)"]),
    ],
)
def test_bad_values_raise_clear_errors(make, words):
    with pytest.raises(ValueError) as info:
        make()
    message = str(info.value)
    for word in words:
        assert word in message, f"{word!r} not in {message!r}"


def test_scalars_become_matrices_and_arrays_are_read_only():
    loop = scalar_loop(A=0.9)
    assert loop.A.shape == (1, 1) and loop.n == 1 and loop.m == 1
    with pytest.raises(ValueError):
        loop.A[0, 0] = 2.0


def test_presets_match_the_paper():
    paper = {"paper_network", "two_loops_no_retx", "two_loops_unsaturated", "async_five_loops"}
    assert set(ebenv.presets()) == paper | {"mixed_plants"}  # mixed_plants: a heterogeneous network, not the paper's
    p = ebenv.preset("paper_network")
    assert (p.M, p.channel.R, p.channel.p_alpha, p.channel.T) == (10, 5, (0.2,) * 5, None)
    assert float(p.loops[0].A[0, 0]) == 1.0 and float(p.loops[0].W[0, 0]) == 1.0
    n = ebenv.preset("two_loops_no_retx")
    assert (n.M, n.channel.R, n.channel.p_alpha) == (2, 1, (0.5,))
    u = ebenv.preset("two_loops_unsaturated")
    assert (u.M, u.channel.R, u.channel.synchronous) == (2, 5, True)
    a = ebenv.preset("async_five_loops")
    assert (a.M, a.channel.R, a.channel.T, a.channel.p_alpha, a.channel.offsets) == (5, 2, 3, (0.4, 0.4), None)
    with pytest.raises(ValueError, match="unknown preset 'nope'; choose one of"):
        ebenv.preset("nope")


def test_replace_validates_again_and_accepts_channel_fields(paper):
    q = paper.replace(R=3, memory=None, M=4)
    assert q.channel.R == 3 and q.channel.p_alpha == (0.2,) * 3 and q.memory is None and q.M == 4
    assert paper.channel.R == 5  # the original is unchanged
    with pytest.raises(ValueError, match="p_alpha"):
        paper.replace(p_alpha=3.0)
    with pytest.raises(ValueError, match="unknown field"):
        paper.replace(colour="red")


def test_toml_round_trip(tmp_path):
    cfg = NetworkConfig(
        loops=(
            scalar_loop(),
            LoopConfig(A=np.eye(2) * 0.9, B=np.ones((2, 1)), W=np.eye(2), X0=np.eye(2), Q1=np.eye(2), Q2=0.1),
        ),
        channel=ChannelConfig(R=2, p_alpha=(0.3, 0.6), T=4, offsets=(1, 3), p_loss=0.05),
        memory=None,
        horizon=77,
    )
    path = ebenv.save_toml(cfg, tmp_path / "net.toml")
    back = ebenv.load_toml(path)
    assert back == cfg
    for name in ebenv.presets():
        p = ebenv.preset(name)
        assert ebenv.load_toml(ebenv.save_toml(p, tmp_path / f"{name}.toml")) == p


def test_toml_preset_and_count(tmp_path):
    (tmp_path / "a.toml").write_text('preset = "paper_network"\nmemory = 2\n[channel]\nR = 3\np_alpha = 0.4\n')
    cfg = ebenv.load_toml(tmp_path / "a.toml")
    assert cfg.M == 10 and cfg.memory == 2 and cfg.channel.R == 3
    (tmp_path / "c.toml").write_text('preset = "async_five_loops"\n[channel]\np_loss = 0.1\n')
    merged = ebenv.load_toml(tmp_path / "c.toml").channel  # [channel] overrides field by field
    assert (merged.R, merged.T, merged.p_alpha, merged.p_loss) == (2, 3, (0.4, 0.4), 0.1)
    (tmp_path / "b.toml").write_text("[channel]\nR = 1\np_alpha = 0.5\n[[loops]]\nA = 1.0\nB = 1.0\ncount = 4\n")
    assert ebenv.load_toml(tmp_path / "b.toml").M == 4


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("R = [", ["not valid TOML"]),
        ('preset = "nope"', ["unknown preset"]),
        ("colour = 1", ["unknown configuration key"]),
        ('preset = "paper_network"\n[channel]\nR = 0\np_alpha = 0.2', ["ChannelConfig.R", ">= 1"]),
        ("[channel]\nR = 1\np_alpha = 0.5", ["without a preset"]),
        ("[channel]\np_alpha = 0.5\n[[loops]]\nA = 1.0\nB = 1.0", ["channel must give R"]),
    ],
)
def test_bad_toml_files(tmp_path, text, words):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError) as info:
        ebenv.load_toml(path)
    for word in words:
        assert word in str(info.value)


def test_missing_file_is_a_value_error(tmp_path):
    with pytest.raises(ValueError, match="cannot read"):
        ebenv.load_toml(tmp_path / "missing.toml")


def test_lqr_deadbeat_for_the_paper_plant(paper):
    from ebenv.control import lqr

    P, L = lqr(paper.loops[0])
    assert math.isclose(float(L[0, 0]), 1.0) and math.isclose(float(P[0, 0]), 1.0)


@pytest.mark.parametrize(
    ("make", "words"),
    [
        (lambda: scalar_loop(A=None), ["LoopConfig.A", "real number"]),
        (lambda: scalar_loop(A=True), ["LoopConfig.A", "real number", "True"]),
        (lambda: scalar_loop(A="1.0"), ["LoopConfig.A", "real number", "'1.0'"]),
        (lambda: scalar_loop(A=[[[1.0]]]), ["LoopConfig.A", "2-D"]),
        (lambda: scalar_loop(A=np.zeros((2, 2, 2))), ["LoopConfig.A", "2-D", "(2, 2, 2)"]),
        (lambda: scalar_loop(A=[[1.0, 2.0], [3.0]]), ["LoopConfig.A", "equal length"]),
        (lambda: scalar_loop(A=[]), ["LoopConfig.A", "empty"]),
        (lambda: scalar_loop(A=10**400), ["LoopConfig.A", "finite"]),
        (lambda: scalar_loop(A=1j), ["LoopConfig.A", "real number"]),
        (lambda: scalar_loop(Q2=np.array(["a"])), ["LoopConfig.Q2", "real numbers"]),
        (lambda: scalar_loop(A=np.eye(2), B=[[1.0], [0.0]], Q2=np.eye(2)), ["LoopConfig.Q2", "(1, 1)"]),
        (lambda: ChannelConfig(R=True, p_alpha=0.2), ["ChannelConfig.R", "integer", "True"]),
        (lambda: ChannelConfig(R="2", p_alpha=0.2), ["ChannelConfig.R", "integer"]),
        (lambda: ChannelConfig(R=2, p_alpha="0.2"), ["ChannelConfig.p_alpha", "[0, 1]"]),
        (lambda: ChannelConfig(R=2, p_alpha=[[0.2, 0.3]]), ["ChannelConfig.p_alpha", "one value per slot"]),
        (lambda: ChannelConfig(R=1, p_alpha=[[0.2]]), ["ChannelConfig.p_alpha[0]", "[0, 1]"]),
        (lambda: ChannelConfig(R=2, p_alpha=None), ["ChannelConfig.p_alpha", "[0, 1]"]),
        (lambda: ChannelConfig(R=2, p_alpha=0.2, p_loss=float("inf")), ["ChannelConfig.p_loss", "[0, 1]"]),
        (lambda: ChannelConfig(R=2, p_alpha=0.2, T=True), ["ChannelConfig.T", "integer"]),
        (lambda: ChannelConfig(R=2, p_alpha=0.2, T=10**9), ["ChannelConfig.T", "<= 100000"]),
        (lambda: ChannelConfig(R=2, p_alpha=0.2, T=3, offsets=1), ["ChannelConfig.offsets", "list"]),
        (lambda: ChannelConfig(R=2, p_alpha=0.2, T=3, offsets=[True]), ["ChannelConfig.offsets[0]", "integer"]),
        (lambda: network(loops="abc"), ["NetworkConfig.loops", "sequence"]),
        (lambda: network(loops=[{"A": 1.0}]), ["NetworkConfig.loops[0]", "LoopConfig"]),
        (lambda: network(channel={"R": 1}), ["NetworkConfig.channel", "ChannelConfig"]),
        (lambda: network(memory=True), ["NetworkConfig.memory", "integer"]),
        (lambda: network(memory=10**9), ["NetworkConfig.memory", "<="]),
        (lambda: network(horizon=2.5), ["NetworkConfig.horizon", "integer"]),
        (lambda: network().replace(M=10**12), ["NetworkConfig.M", "<= 100000"]),
        (lambda: network().replace(M=2, loops=(scalar_loop(),)), ["M or loops"]),
        (lambda: network().replace(channel=3, R=2), ["NetworkConfig.channel", "ChannelConfig"]),
        (lambda: NetworkConfig.from_dict([]), ["must be a table"]),
        (lambda: NetworkConfig.from_dict({1: 2}), ["not a string"]),
        (lambda: NetworkConfig.from_dict({"preset": ["paper_network"]}), ["preset", "must be a string"]),
        (lambda: ebenv.preset(None), ["preset", "must be a string"]),
        (lambda: ebenv.save_toml("not a config", "x.toml"), ["NetworkConfig"]),
    ],
)
def test_bad_keyword_arguments_raise_clear_errors(make, words):
    with pytest.raises(ValueError) as info:
        make()
    message = str(info.value)
    assert "\n" not in message
    for word in words:
        assert word in message, f"{word!r} not in {message!r}"


def test_save_toml_is_atomic_and_names_unwritable_paths(tmp_path, paper):
    path = ebenv.save_toml(paper, tmp_path / "net.toml")
    assert ebenv.load_toml(path) == paper and [p.name for p in tmp_path.iterdir()] == ["net.toml"]
    with pytest.raises(ValueError, match="cannot write configuration file"):
        ebenv.save_toml(paper, tmp_path / "missing" / "net.toml")
    with pytest.raises(ValueError, match="cannot write configuration file"):
        ebenv.save_toml(paper, tmp_path)


def test_negative_zero_does_not_break_hashing():
    assert hash(scalar_loop(Q2=-0.0)) == hash(scalar_loop(Q2=0.0))
    assert scalar_loop(A=np.int64(1), B=np.float32(1.0)) == scalar_loop()
