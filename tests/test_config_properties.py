"""Property tests: any input to the configuration ends in a valid config or a one-line ValueError.

Inputs are generated from the real schema (valid dictionaries of loops and a channel, with or
without a preset) and then mutated at random places: wrong types, nested lists, strings,
booleans, NaN/inf, out-of-range numbers, deleted and unknown keys. The same dictionaries are
also written as TOML and corrupted byte by byte, and random bytes are loaded as files. Valid
configurations must round-trip through TOML exactly.
"""

import copy
import datetime
import math

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import ebenv
from ebenv import ChannelConfig, LoopConfig, NetworkConfig
from ebenv.config import preset_description
from ebenv.errors import InvalidInputError

SETTINGS = settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
nonneg = st.floats(min_value=0.0, max_value=1e3, allow_nan=False, allow_infinity=False)
probability = st.floats(min_value=0.0, max_value=1.0)


def assert_clean_error(exc: ValueError) -> None:
    """A configuration error is one short line that is not empty."""
    message = str(exc)
    assert message and "\n" not in message and len(message) < 600, message
    assert isinstance(exc, InvalidInputError), (
        f"a plain {type(exc).__name__} would be a traceback in the CLI: {message}"
    )


def outcome(make):
    """Run ``make``; it must return a NetworkConfig or raise a clean ValueError."""
    try:
        result = make()
    except ValueError as exc:
        assert_clean_error(exc)
        return None
    assert isinstance(result, NetworkConfig)
    return result


# --------------------------------------------------------------------------- valid inputs


@st.composite
def matrices(draw, rows: int, cols: int, elements=finite):
    """A ``rows x cols`` matrix, written as a scalar, a flat list or a list of rows when possible."""
    data = [[draw(elements) for _ in range(cols)] for _ in range(rows)]
    if rows == cols == 1 and draw(st.booleans()):
        return data[0][0]
    if cols == 1 and draw(st.booleans()):
        return [r[0] for r in data]
    return data


@st.composite
def psd_matrices(draw, size: int):
    """A symmetric PSD matrix: a non-negative scalar (c I) or a non-negative diagonal."""
    if draw(st.booleans()):
        return draw(nonneg)
    diag = [draw(nonneg) for _ in range(size)]
    return [[diag[i] if i == j else 0.0 for j in range(size)] for i in range(size)]


@st.composite
def loop_tables(draw):
    """A valid ``[[loops]]`` table (A, B and some of W, X0, Q1, Q2, count)."""
    n = draw(st.integers(1, 3))
    m = draw(st.integers(1, 2))
    table = {"A": draw(matrices(n, n)), "B": draw(matrices(n, m))}
    for name, size in (("W", n), ("X0", n), ("Q1", n), ("Q2", m)):
        if draw(st.booleans()):
            table[name] = draw(psd_matrices(size))
    if draw(st.booleans()):
        table["count"] = draw(st.integers(1, 4))
    return table


@st.composite
def channel_tables(draw, M: int):
    """A valid ``[channel]`` table for ``M`` loops."""
    R = draw(st.integers(1, 6))
    table = {"R": R}
    table["p_alpha"] = draw(st.one_of(probability, st.lists(probability, min_size=R, max_size=R)))
    if draw(st.booleans()):
        table["p_loss"] = draw(probability)
    if draw(st.booleans()):
        T = draw(st.integers(R, R + 5))
        table["T"] = T
        if draw(st.booleans()):
            table["offsets"] = draw(st.lists(st.integers(0, T - 1), min_size=M, max_size=M))
    return table


def loop_count(data) -> int:
    """M of a configuration dictionary whose loops (or preset) are valid."""
    if "loops" in data:
        return sum(t.get("count", 1) for t in data["loops"])
    return ebenv.preset(data["preset"]).M


@st.composite
def config_dicts(draw):
    """A valid configuration dictionary, from scratch or over a preset."""
    data = {}
    if draw(st.booleans()):
        data["preset"] = draw(st.sampled_from(ebenv.presets()))
    if "preset" not in data or draw(st.booleans()):
        data["loops"] = draw(st.lists(loop_tables(), min_size=1, max_size=3))
    if "preset" not in data or draw(st.booleans()):
        M = loop_count(data)
        channel = draw(channel_tables(M))
        if "preset" in data:  # a [channel] table may override only some fields
            keep = draw(st.sets(st.sampled_from(sorted(channel))))
            channel = {k: v for k, v in channel.items() if k in keep or k == "R"}
            if "T" not in channel:
                channel.pop("offsets", None)
                if ebenv.preset(data["preset"]).channel.T is not None:  # the preset's T may be < R
                    channel["T"] = channel["R"] + draw(st.integers(0, 2))
        data["channel"] = channel
    if draw(st.booleans()):
        data["memory"] = draw(st.one_of(st.integers(1, 20), st.just("none")))
    if draw(st.booleans()):
        data["horizon"] = draw(st.integers(1, 10**6))
    return data


# --------------------------------------------------------------------------- mutations

BAD_VALUES = [
    None,
    True,
    False,
    "x",
    "0.5",
    "",
    math.nan,
    math.inf,
    -math.inf,
    -1,
    -0.5,
    0,
    1.5,
    2,
    10**30,
    10**400,
    1e308,
    [],
    [[]],
    [[[1.0]]],
    [1.0, [2.0]],
    [[1.0, 2.0], [3.0]],
    [1, "a"],
    [True, False],
    [math.nan],
    {},
    {"a": 1},
    {"A": 1.0, "B": 1.0},
    [{"A": 1.0, "B": 1.0}],
    datetime.date(2020, 1, 1),
    datetime.time(12, 0),
    np.float64(np.nan),
    np.bool_(True),
    np.array([[1.0, 2.0]]),
    np.zeros((2, 2, 2)),
    np.array(["a"]),
    1j,
    b"bytes",
    object(),
]

bad_values = st.one_of(
    st.sampled_from(BAD_VALUES).map(copy.deepcopy),  # a copy: mutations must not change BAD_VALUES
    st.integers(-(10**20), 10**20),
    st.floats(),
    st.text(max_size=5),
    st.lists(st.one_of(st.floats(), st.integers(), st.booleans()), max_size=4),
    st.lists(st.lists(st.floats(), max_size=3), max_size=3),
)


def paths(value, prefix=()):
    """Every place (a tuple of keys and indices) inside nested dicts and lists."""
    yield prefix
    if isinstance(value, dict):
        for k, v in value.items():
            yield from paths(v, (*prefix, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from paths(v, (*prefix, i))


def get(value, path):
    """The item of nested dicts and lists at ``path``."""
    for key in path:
        value = value[key]
    return value


@st.composite
def mutated(draw, base):
    """``base`` with one to three random changes at random places."""
    data = copy.deepcopy(base)
    if draw(st.sampled_from(range(20))) == 7:  # now and then (1 in 20) the whole input is wrong
        return draw(bad_values)
    for _ in range(draw(st.integers(1, 3))):
        places = list(paths(data))[1:]
        if not places:
            break
        path = draw(st.sampled_from(places))
        kind = draw(st.sampled_from(["replace", "delete", "add", "wrap", "unwrap"]))
        parent, key = get(data, path[:-1]), path[-1]
        current = parent[key]
        if kind == "replace":
            parent[key] = draw(bad_values)
        elif kind == "delete":
            del parent[key]
        elif kind == "add" and isinstance(parent, dict):
            parent[draw(st.sampled_from(["colour", "a", "count", "T", "offsets", "W", "preset"]))] = draw(bad_values)
        elif kind == "wrap":
            parent[key] = [current]
        elif kind == "unwrap" and isinstance(current, list) and current:
            parent[key] = current[0]
    return data


# --------------------------------------------------------------------------- properties


@SETTINGS
@given(config_dicts())
def test_valid_dicts_build_and_round_trip(data):
    config = NetworkConfig.from_dict(data)
    assert NetworkConfig.from_dict(config.to_dict()) == config


@SETTINGS
@given(config_dicts().flatmap(mutated))
def test_mutated_dicts_end_in_a_config_or_a_value_error(data):
    outcome(lambda: NetworkConfig.from_dict(data))


@SETTINGS
@given(st.data())
def test_mutated_keyword_arguments(data):
    loop = dict(data.draw(loop_tables()))
    loop.pop("count", None)
    loop = data.draw(mutated(loop))
    assume(isinstance(loop, dict) and {"A", "B"} <= set(loop) and set(loop) <= {"A", "B", "W", "X0", "Q1", "Q2"})
    try:
        LoopConfig(**loop)
    except ValueError as exc:
        assert_clean_error(exc)
    channel = data.draw(channel_tables(2).flatmap(mutated))
    assume(isinstance(channel, dict) and {"R", "p_alpha"} <= set(channel))
    assume(set(channel) <= {"R", "p_alpha", "T", "offsets", "p_loss"})
    try:
        ChannelConfig(**channel)
    except ValueError as exc:
        assert_clean_error(exc)
    changes = data.draw(
        st.dictionaries(st.sampled_from(["M", "R", "p_alpha", "T", "memory", "horizon", "p_loss"]), bad_values)
    )
    outcome(lambda: ebenv.preset("paper_network").replace(**changes))


def toml_text(data) -> str:
    """TOML text of ``data``, or nothing when TOML cannot express it (None, NaN in ints, ...)."""
    try:
        return tomli_w.dumps(data)
    except (TypeError, ValueError):
        assume(False)
        raise


@st.composite
def corrupted(draw, raw: bytes):
    """``raw`` with a few bytes replaced, inserted or removed."""
    out = bytearray(raw)
    for _ in range(draw(st.integers(0, 4))):
        pos = draw(st.integers(0, len(out)))
        action = draw(st.sampled_from(["set", "insert", "delete"]))
        byte = draw(st.integers(0, 255))
        if action == "insert" or pos == len(out):
            out.insert(pos, byte)
        elif action == "set":
            out[pos] = byte
        else:
            del out[pos]
    return bytes(out)


@SETTINGS
@given(st.data())
def test_mutated_and_corrupted_toml_files(tmp_path_factory, data):
    base = data.draw(config_dicts().flatmap(mutated))
    assume(isinstance(base, dict))
    raw = toml_text(base).encode("utf-8")
    raw = data.draw(corrupted(raw))
    path = tmp_path_factory.mktemp("toml") / "net.toml"
    path.write_bytes(raw)
    outcome(lambda: ebenv.load_toml(path))


@SETTINGS
@given(st.binary(max_size=200) | st.text(max_size=100).map(lambda t: t.encode("utf-8", "surrogatepass")))
def test_random_bytes_as_a_toml_file(tmp_path_factory, raw):
    path = tmp_path_factory.mktemp("bytes") / "net.toml"
    path.write_bytes(raw)
    outcome(lambda: ebenv.load_toml(path))


@SETTINGS
@given(config_dicts())
def test_valid_configs_round_trip_through_toml_exactly(tmp_path_factory, data):
    config = NetworkConfig.from_dict(data)
    path = ebenv.save_toml(config, tmp_path_factory.mktemp("rt") / "net.toml")
    back = ebenv.load_toml(path)
    assert back == config
    assert back.to_dict() == config.to_dict()
    assert hash(back) == hash(config)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # overflow inside the Riccati iteration
@settings(max_examples=60, deadline=None)
@given(config_dicts())
def test_lqr_of_a_valid_loop_is_a_gain_or_a_value_error(data):
    from ebenv.control import lqr

    for loop in NetworkConfig.from_dict(data).loops[:3]:
        try:
            lqr(loop)
        except ValueError as exc:
            assert_clean_error(exc)


# --------------------------------------------------------------------------- the cases

SCRATCH = "[channel]\nR = 2\np_alpha = 0.2\n"
LOOP = "[[loops]]\nA = 1.0\nB = 1.0\n"


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ('preset = ["paper_network"]', ["preset", "must be a string", "paper_network"]),
        ("preset = 3", ["preset", "must be a string"]),
        ('preset = "nope"', ["unknown preset 'nope'", "choose one of"]),
        (SCRATCH + LOOP * 2 + "[[loops]]\nA = [[1.0, 2.0]]\nB = 1.0\n", ["loops[2].A", "square"]),
        (SCRATCH + LOOP + "[[loops]]\nA = 1.0\nB = 1.0\nW = [[1.0, 0.0], [0.0, 1.0]]\n", ["loops[1].W", "(1, 1)"]),
        (SCRATCH + "[[loops]]\nA = [[1.0, 0.0], [0.0, 1.0]]\nB = [1.0]\n", ["loops[0].B", "rows"]),
        (SCRATCH + "[[loops]]\nA = [[1.0, 0.0], [0.0, 1.0]]\nB = [1.0, 1.0]\nQ2 = [[1.0, 0.0]]\n", ["loops[0].Q2"]),
        (SCRATCH + "[[loops]]\nA = 1.0\nB = 1.0\nW = -1.0\n", ["loops[0].W", "positive semidefinite"]),
        (SCRATCH + "[[loops]]\nA = [[1.0, 2.0], [3.0]]\nB = 1.0\n", ["loops[0].A", "equal length"]),
        (SCRATCH + "[[loops]]\nA = [[[1.0]]]\nB = 1.0\n", ["loops[0].A", "2-D"]),
        (SCRATCH + '[[loops]]\nA = "1.0"\nB = 1.0\n', ["loops[0].A", "real number"]),
        (SCRATCH + "[[loops]]\nA = true\nB = 1.0\n", ["loops[0].A", "real number"]),
        (SCRATCH + "[[loops]]\nA = nan\nB = 1.0\n", ["loops[0].A", "finite"]),
        (SCRATCH + "[[loops]]\nA = 1.0\nB = inf\n", ["loops[0].B", "finite"]),
        (SCRATCH + "[[loops]]\nA = []\nB = 1.0\n", ["loops[0].A", "empty"]),
        (SCRATCH + "[[loops]]\nB = 1.0\n", ["loops[0] must give A"]),
        (SCRATCH + "[[loops]]\nA = 1.0\nB = 1.0\ncolour = 1\n", ["loops[0]", "unknown key", "colour"]),
        (SCRATCH + "[[loops]]\nA = 1.0\nB = 1.0\ncount = true\n", ["loops[0].count", "integer >= 1"]),
        (SCRATCH + "[[loops]]\nA = 1.0\nB = 1.0\ncount = 10000000000\n", ["loops[0].count", "<= 100000"]),
        (SCRATCH + "loops = 1\n", ["unknown key", "loops"]),  # under [channel]
        ("loops = []\n" + SCRATCH, ["loops", "at least one"]),
        ("loops = [1]\n" + SCRATCH, ["loops[0]", "table"]),
        ("[channel]\nR = 3\np_alpha = [0.1, 0.2, 1.5]\n" + LOOP, ["channel.p_alpha[2]", "[0, 1]"]),
        ("[channel]\nR = 2\np_alpha = [[0.1, 0.2]]\n" + LOOP, ["channel.p_alpha", "one value per slot"]),
        ("[channel]\nR = 1\np_alpha = [[0.1]]\n" + LOOP, ["channel.p_alpha[0]", "[0, 1]"]),
        ('[channel]\nR = 2\np_alpha = "0.2"\n' + LOOP, ["channel.p_alpha", "[0, 1]", "'0.2'"]),
        ("[channel]\nR = 2\np_alpha = nan\n" + LOOP, ["channel.p_alpha", "[0, 1]", "nan"]),
        ("[channel]\nR = true\np_alpha = 0.2\n" + LOOP, ["channel.R", "integer >= 1", "True"]),
        ("[channel]\nR = 2.5\np_alpha = 0.2\n" + LOOP, ["channel.R", "integer"]),
        ('[channel]\nR = "2"\np_alpha = 0.2\n' + LOOP, ["channel.R", "integer"]),
        ("[channel]\nR = 256\np_alpha = 0.2\n" + LOOP, ["channel.R", "<= 255"]),
        ("[channel]\nR = -1\np_alpha = 0.2\n" + LOOP, ["channel.R", ">= 1"]),
        ("[channel]\nR = 2\np_alpha = 0.2\nT = 1\n" + LOOP, ["channel.T", ">= 2"]),
        ("[channel]\nR = 2\np_alpha = 0.2\nT = 4\noffsets = [4]\n" + LOOP, ["channel.offsets[0]", "T = 4"]),
        ("[channel]\nR = 2\np_alpha = 0.2\nT = 4\noffsets = [0, 1]\n" + LOOP, ["channel.offsets", "M = 1"]),
        ("[channel]\nR = 2\np_alpha = 0.2\noffsets = [0]\n" + LOOP, ["channel.offsets", "asynchronous"]),
        ("[channel]\nR = 2\np_alpha = 0.2\np_loss = -0.1\n" + LOOP, ["channel.p_loss", "[0, 1]"]),
        ("[channel]\nR = 2\np_alpha = 0.2\ncolour = 1\n" + LOOP, ["channel", "unknown key", "colour"]),
        ("channel = 1\n" + LOOP, ["channel", "table"]),
        ('preset = "paper_network"\nmemory = 0\n', ["memory", ">= 1"]),
        ('preset = "paper_network"\nmemory = true\n', ["memory", "integer"]),
        ('preset = "paper_network"\nmemory = "forever"\n', ["memory", '"none"']),
        ('preset = "paper_network"\nhorizon = 1979-05-27\n', ["horizon", "integer"]),
        ('preset = "paper_network"\nhorizon = -5\n', ["horizon", ">= 1"]),
        ("colour = 1\n", ["unknown configuration key", "colour"]),
        ("", ["without a preset"]),
        ("R = [", ["not valid TOML"]),
        ("a = " + "[" * 3000 + "]" * 3000, ["not valid TOML", "nested too deeply"]),
    ],
)
def test_bad_toml_names_the_file_and_the_parameter(tmp_path, text, words):
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError) as info:
        ebenv.load_toml(path)
    message = str(info.value)
    assert_clean_error(info.value)
    assert "bad.toml" in message
    for word in words:
        assert word in message, f"{word!r} not in {message!r}"


def test_unreadable_files_name_the_file(tmp_path):
    (tmp_path / "latin1.toml").write_bytes("horizon = 5 # caf\xe9\n".encode("latin-1"))
    cases = {
        tmp_path / "latin1.toml": ["latin1.toml", "not UTF-8", "0xe9"],
        tmp_path / "missing.toml": ["missing.toml", "cannot read", "No such file"],
        tmp_path: ["cannot read", "folder"],
    }
    for path, words in cases.items():
        with pytest.raises(ValueError) as info:
            ebenv.load_toml(path)
        assert_clean_error(info.value)
        for word in words:
            assert word in str(info.value), (word, str(info.value))
    with pytest.raises(ValueError, match="str or a Path"):
        ebenv.load_toml(3)


def test_a_byte_order_mark_is_allowed(tmp_path):
    path = tmp_path / "bom.toml"
    path.write_bytes(b'\xef\xbb\xbfpreset = "two_loops_no_retx"\n')
    assert ebenv.load_toml(path) == ebenv.preset("two_loops_no_retx")


def test_preset_descriptions_are_plain_text():
    for name in ebenv.presets():
        text = preset_description(name)
        assert text.startswith("the paper's") and "Example 6." in text  # the paper's own example numbers
        assert "Ex:" not in text and "``" not in text and "\n" not in text
    with pytest.raises(ValueError, match="must be a string"):
        preset_description(["paper_network"])
