"""Benchmark of ebenv's simulator and environments, in one run, on one core.

Measures, each as the median over several timed repeats after a warm-up:

1. ``engine``: :class:`~ebenv.core.engine.NetworkEngine` throughput in loop-periods per second
   on ``preset("paper_network")`` (M = 10) with ``Threshold(1.0)`` as the decisions callable,
   for each batch size N (``--sizes``); and ``numpy_gauss_rate``, the rate at which
   ``rng.standard_normal(out=buf)`` fills a preallocated float64 buffer of ``N * M`` numbers
   at the largest N, with the ratio of the engine's rate to it at that N.
2. ``parallel``: ``ebenv.parallel_env()`` steps per second (M = 10, random actions, reset
   when ``env.agents`` is empty), the same for mpe2's ``simple_spread`` with 10 agents, and
   the ratio ours / theirs.
3. ``vec``: ``NetworkVecEnv`` agent-steps per second (``steps * N * M``) with precomputed
   random actions (no policy), for each N (``--vec-sizes``).
4. ``aec``: ``pettingzoo.test.performance_benchmark`` on ``ebenv.env()`` (turns and cycles
   per second, parsed from what it prints; it always runs for about 5 s).

JSON written by ``--out FILE`` (rates are per second; size keys are strings)::

    machine:  processor, cpu_model, machine, platform, cpu_count, python, numpy, threads_env
    settings: quick, repeats, min_time_s, warmup_s
    engine:   loop_periods_per_s {N: rate}, numpy_gauss_rate, gauss_size, largest_n,
              engine_over_gauss, target_loop_periods_per_s
    parallel: ebenv_steps_per_s, mpe2_steps_per_s, ebenv_over_mpe2, mpe2_env, mpe2_error,
              max_cycles, target_steps_per_s, target_ratio
    vec:      agent_steps_per_s {N: rate}, target_agent_steps_per_s, error
    aec:      turns_per_s, cycles_per_s
    elapsed_s

``mpe2_steps_per_s`` and ``ebenv_over_mpe2`` are ``null`` (and ``mpe2_error`` says why) when
mpe2 cannot be imported (it comes with the ``bench`` extra: ``pip install -e ".[bench]"``);
``vec.agent_steps_per_s`` is empty (and ``vec.error`` says why) without stable-baselines3 (the
``rl`` extra). Thread counts: numpy is limited to one thread through ``OMP_NUM_THREADS`` /
``OPENBLAS_NUM_THREADS`` / ``MKL_NUM_THREADS``, set by this script before numpy is imported
(it is a script, not part of the installed ``ebenv`` package; ``ebenv bench`` runs it).

Usage::

    python scripts/bench.py [--quick] [--sizes 1 4 16 ...] [--vec-sizes 64 256 1024] [--out FILE]
    ebenv bench [--quick] [--out FILE]      # the same, from a source checkout
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import contextlib  # noqa: E402
import io  # noqa: E402
import platform  # noqa: E402
import re  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

import ebenv  # noqa: E402
from ebenv.core.engine import NetworkEngine  # noqa: E402
from ebenv.triggers import Threshold  # noqa: E402

ENGINE_SIZES = (1, 4, 16, 64, 256, 1024, 4096, 16384)
VEC_SIZES = (64, 256, 1024)
QUICK_ENGINE_SIZES = (1, 64, 1024)
QUICK_VEC_SIZES = (64,)
MAX_CYCLES = 100  # episode length of both ParallelEnvs (ours and mpe2's), resets included in the timing

TARGET_ENGINE = 2e7
TARGET_PARALLEL = 1e4
TARGET_RATIO = 10.0
TARGET_VEC = 1e6


@dataclass(frozen=True)
class Timing:
    """How to time one measurement: ``repeats`` runs of at least ``min_time`` s after ``warmup`` s."""

    repeats: int = 5
    min_time: float = 0.3
    warmup: float = 0.2


FULL = Timing(repeats=7, min_time=0.3, warmup=0.2)
QUICK = Timing(repeats=3, min_time=0.05, warmup=0.02)


# ---------------------------------------------------------------------------------------------- timing


def _note(text: str) -> None:
    """One line on stderr about a measurement left out."""
    print(f"bench: note: {text}", file=sys.stderr)


def _run_for(fn: Callable[[], Any], seconds: float) -> tuple[int, float]:
    """Call ``fn`` until ``seconds`` have passed; return the number of calls and the elapsed time."""
    calls = 0
    start = time.perf_counter()
    while True:
        fn()
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return calls, elapsed


def median_rate(fn: Callable[[], Any], units_per_call: float, timing: Timing) -> float:
    """Median over ``timing.repeats`` runs of ``units_per_call * calls / elapsed``, after a warm-up."""
    _run_for(fn, timing.warmup)
    rates = []
    for _ in range(timing.repeats):
        calls, elapsed = _run_for(fn, timing.min_time)
        rates.append(units_per_call * calls / elapsed)
    return statistics.median(rates)


# ---------------------------------------------------------------------------------------------- machine


def cpu_model() -> str:
    """The CPU's model name from ``/proc/cpuinfo`` (Linux), else ``"unknown"``."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def machine_info() -> dict[str, Any]:
    """Processor, core count, Python and numpy versions, and the thread-count variables."""
    return {
        "processor": platform.processor(),
        "cpu_model": cpu_model(),
        "machine": platform.machine(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "threads_env": {v: os.environ.get(v) for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")},
    }


# ---------------------------------------------------------------------------------------------- 1. engine


def engine_rate(n_networks: int, timing: Timing, seed: int = 0) -> float:
    """Loop-periods per second of ``engine.step(Threshold(1.0))`` on paper_network with N networks."""
    config = ebenv.preset("paper_network")
    engine = NetworkEngine(config, n_networks, seed=seed)
    trigger = Threshold(1.0)
    return median_rate(lambda: engine.step(trigger), n_networks * config.M, timing)


def gauss_rate(size: int, timing: Timing, seed: int = 0) -> float:
    """Float64 standard normals per second drawn by ``rng.standard_normal(out=buf)``, ``buf.size == size``."""
    rng = np.random.default_rng(seed)
    buf = np.empty(size)
    return median_rate(lambda: rng.standard_normal(out=buf), size, timing)


def bench_engine(sizes: Sequence[int], timing: Timing) -> dict[str, Any]:
    """Engine rates for every N in ``sizes`` and the Gaussian-draw rate at the largest N."""
    M = ebenv.preset("paper_network").M
    rates = {str(n): engine_rate(n, timing) for n in sizes}
    largest = max(sizes)
    g = gauss_rate(largest * M, timing)
    return {
        "loop_periods_per_s": rates,
        "numpy_gauss_rate": g,
        "gauss_size": largest * M,
        "largest_n": largest,
        "engine_over_gauss": rates[str(largest)] / g,
        "target_loop_periods_per_s": TARGET_ENGINE,
    }


# ---------------------------------------------------------------------------------------------- 2. ParallelEnv


def parallel_rate(env: Any, timing: Timing, seed: int = 0, n_actions: int = 256) -> float:
    """Steps per second of a PettingZoo ``ParallelEnv`` with precomputed random Discrete actions.

    The env is reset whenever ``env.agents`` is empty; the resets are part of the timing.
    """
    env.reset(seed=seed)
    agents = list(env.possible_agents)
    rng = np.random.default_rng(seed)
    sizes = [int(env.action_space(a).n) for a in agents]
    pool = [{a: int(rng.integers(k)) for a, k in zip(agents, sizes)} for _ in range(n_actions)]
    state = {"i": 0}

    def step() -> None:
        if not env.agents:
            env.reset()
        env.step(pool[state["i"] % n_actions])
        state["i"] += 1

    return median_rate(step, 1, timing)


def make_mpe2_spread(n_agents: int, max_cycles: int) -> tuple[Any, str]:
    """mpe2's ``simple_spread`` ParallelEnv (v3 if present, else the newest version mpe2 ships)."""
    import mpe2

    for name in ("simple_spread_v3", "simple_spread_v4"):
        try:
            module = __import__(f"mpe2.{name}", fromlist=["parallel_env"])
        except ImportError:
            continue
        env = module.parallel_env(N=n_agents, continuous_actions=False, max_cycles=max_cycles)
        return env, f"mpe2 {mpe2.__version__} {name}"
    raise ImportError("mpe2 has no simple_spread_v3 or simple_spread_v4")


def bench_parallel(timing: Timing, max_cycles: int = MAX_CYCLES) -> dict[str, Any]:
    """ebenv's ParallelEnv (M = 10) against mpe2's simple_spread with 10 agents, same stepping loop."""
    env = ebenv.parallel_env(max_cycles=max_cycles)
    ours = parallel_rate(env, timing)
    out: dict[str, Any] = {
        "ebenv_steps_per_s": ours,
        "mpe2_steps_per_s": None,
        "ebenv_over_mpe2": None,
        "mpe2_env": None,
        "mpe2_error": None,
        "max_cycles": max_cycles,
        "target_steps_per_s": TARGET_PARALLEL,
        "target_ratio": TARGET_RATIO,
    }
    try:
        spread, name = make_mpe2_spread(len(env.possible_agents), max_cycles)
    except ImportError as exc:
        out["mpe2_error"] = f"mpe2 not importable: {exc}"
        _note(f'no comparison with mpe2 ({exc}); install the bench extra: pip install -e ".[bench]"')
        return out
    theirs = parallel_rate(spread, timing)
    spread.close()
    out.update(mpe2_steps_per_s=theirs, ebenv_over_mpe2=ours / theirs, mpe2_env=name)
    return out


# ---------------------------------------------------------------------------------------------- 3. VecEnv


def vec_rate(n_networks: int, timing: Timing, seed: int = 0, n_actions: int = 8) -> float:
    """Agent-steps per second of ``NetworkVecEnv`` (``step_async`` + ``step_wait``), no policy."""
    from ebenv.envs.vec import NetworkVecEnv

    venv = NetworkVecEnv("paper_network", n_networks=n_networks, seed=seed)
    venv.reset()
    rng = np.random.default_rng(seed)
    pool = [rng.integers(0, 2, size=venv.num_envs) for _ in range(n_actions)]
    state = {"i": 0}

    def step() -> None:
        venv.step_async(pool[state["i"] % n_actions])
        venv.step_wait()
        state["i"] += 1

    return median_rate(step, venv.num_envs, timing)


def bench_vec(sizes: Sequence[int], timing: Timing) -> dict[str, Any]:
    """VecEnv agent-steps per second for every N in ``sizes`` (none without stable-baselines3)."""
    out: dict[str, Any] = {"agent_steps_per_s": {}, "target_agent_steps_per_s": TARGET_VEC, "error": None}
    try:
        import stable_baselines3  # noqa: F401 - NetworkVecEnv is a stable-baselines3 VecEnv
    except ImportError as exc:
        out["error"] = f"stable-baselines3 not importable: {exc}"
        _note(f'no VecEnv measurement ({exc}); install the rl extra: pip install -e ".[rl]"')
        return out
    out["agent_steps_per_s"] = {str(n): vec_rate(n, timing) for n in sizes}
    return out


# ---------------------------------------------------------------------------------------------- 4. AEC


_PB_PATTERN = re.compile(r"([0-9.eE+-]+) (turns|cycles) per second")


def parse_performance_benchmark(text: str) -> dict[str, float]:
    """``{"turns_per_s", "cycles_per_s"}`` from what ``performance_benchmark`` printed."""
    found = {kind: float(value) for value, kind in _PB_PATTERN.findall(text)}
    missing = {"turns", "cycles"} - found.keys()
    if missing:
        raise ValueError(f"performance_benchmark output lacks {sorted(missing)}: {text!r}")
    return {"turns_per_s": found["turns"], "cycles_per_s": found["cycles"]}


def bench_aec() -> dict[str, float]:
    """PettingZoo's ``performance_benchmark`` on ``ebenv.env()`` (runs for about 5 s)."""
    from pettingzoo.test import performance_benchmark

    env = ebenv.env()
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        performance_benchmark(env)
    return parse_performance_benchmark(buf.getvalue())


# ---------------------------------------------------------------------------------------------- report


def run_all(
    engine_sizes: Sequence[int] = ENGINE_SIZES, vec_sizes: Sequence[int] = VEC_SIZES, quick: bool = False
) -> dict[str, Any]:
    """Every measurement, as one JSON-ready dictionary (keys in the module docstring)."""
    timing = QUICK if quick else FULL
    start = time.perf_counter()
    results: dict[str, Any] = {
        "machine": machine_info(),
        "settings": {
            "quick": quick,
            "repeats": timing.repeats,
            "min_time_s": timing.min_time,
            "warmup_s": timing.warmup,
        },
    }
    results["engine"] = bench_engine(engine_sizes, timing)
    results["parallel"] = bench_parallel(timing)
    results["vec"] = bench_vec(vec_sizes, timing)
    results["aec"] = bench_aec()
    results["elapsed_s"] = time.perf_counter() - start
    return results


def _fmt(x: float | None) -> str:
    if x is None:
        return "n/a"
    return f"{x:.3g}" if abs(x) < 1e3 else f"{x:,.0f}"


def _verdict(value: float | None, target: float) -> str:
    if value is None:
        return "n/a"
    return "yes" if value >= target else "no"


def format_table(results: dict[str, Any]) -> str:
    """A markdown report: machine line, then one table row per measurement."""
    m, eng, par, vec, aec = (results[k] for k in ("machine", "engine", "parallel", "vec", "aec"))
    lines = [
        f"Machine: {m['cpu_model']} (platform.processor() = {m['processor']!r}, {m['machine']}), "
        f"os.cpu_count() = {m['cpu_count']}, {m['platform']}; "
        f"Python {m['python']}, numpy {m['numpy']}; threads: {m['threads_env']}",
        f"Timing: median of {results['settings']['repeats']} repeats of >= {results['settings']['min_time_s']} s "
        f"after a warm-up{' (quick)' if results['settings']['quick'] else ''}; total {results['elapsed_s']:.1f} s",
        "",
        "| measurement | N | rate (/s) | target | meets target |",
        "|---|---:|---:|---:|:---:|",
    ]
    largest = str(eng["largest_n"])
    for n, rate in eng["loop_periods_per_s"].items():
        target = _fmt(TARGET_ENGINE) if n == largest else ""
        meets = _verdict(rate, TARGET_ENGINE) if n == largest else ""
        lines.append(f"| engine loop-periods (Threshold(1.0)) | {n} | {_fmt(rate)} | {target} | {meets} |")
    lines.append(
        f"| numpy standard_normal(out=buf), float64 | {eng['gauss_size']:,} numbers | "
        f"{_fmt(eng['numpy_gauss_rate'])} | | |"
    )
    lines.append(f"| engine / gaussian rate (N={largest}) | {largest} | {eng['engine_over_gauss']:.1%} | ~40% | |")
    lines.append(
        f"| ebenv ParallelEnv.step (M=10) | 1 | {_fmt(par['ebenv_steps_per_s'])} | "
        f"{_fmt(TARGET_PARALLEL)} | {_verdict(par['ebenv_steps_per_s'], TARGET_PARALLEL)} |"
    )
    mpe_label = par["mpe2_env"] or f"mpe2 simple_spread ({par['mpe2_error']})"
    lines.append(f"| {mpe_label} ParallelEnv.step (N=10 agents) | 1 | {_fmt(par['mpe2_steps_per_s'])} | | |")
    ratio = par["ebenv_over_mpe2"]
    lines.append(
        f"| ebenv / mpe2 ParallelEnv steps | | {'n/a' if ratio is None else f'{ratio:.1f}x'} | "
        f"{TARGET_RATIO:.0f}x | {_verdict(ratio, TARGET_RATIO)} |"
    )
    if vec.get("error"):
        lines.append(f"| NetworkVecEnv agent-steps (no policy; {vec['error']}) | | n/a | {_fmt(TARGET_VEC)} | n/a |")
    for n, rate in vec["agent_steps_per_s"].items():
        lines.append(
            f"| NetworkVecEnv agent-steps (no policy) | {n} | {_fmt(rate)} | {_fmt(TARGET_VEC)} | "
            f"{_verdict(rate, TARGET_VEC)} |"
        )
    lines.append(f"| pettingzoo performance_benchmark(ebenv.env()) turns | 1 | {_fmt(aec['turns_per_s'])} | | |")
    lines.append(f"| pettingzoo performance_benchmark(ebenv.env()) cycles | 1 | {_fmt(aec['cycles_per_s'])} | | |")
    return "\n".join(lines)


def _positive_ints(values: Sequence[str]) -> list[int]:
    out = [int(v) for v in values]
    if any(v < 1 for v in out):
        raise argparse.ArgumentTypeError("sizes must be integers >= 1")
    return out


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Command-line options (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes and short repeats (smoke test, < 20 s)")
    parser.add_argument("--sizes", nargs="+", type=int, default=None, help="engine batch sizes N")
    parser.add_argument("--vec-sizes", nargs="+", type=int, default=None, help="NetworkVecEnv batch sizes N")
    parser.add_argument("--out", type=str, default=None, help="write the results as JSON to this file")
    args = parser.parse_args(argv)
    if args.sizes is None:
        args.sizes = list(QUICK_ENGINE_SIZES if args.quick else ENGINE_SIZES)
    if args.vec_sizes is None:
        args.vec_sizes = list(QUICK_VEC_SIZES if args.quick else VEC_SIZES)
    try:
        args.sizes, args.vec_sizes = _positive_ints(args.sizes), _positive_ints(args.vec_sizes)
    except argparse.ArgumentTypeError as exc:
        parser.error(str(exc))
    return args


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run the benchmark, print the markdown table, optionally write JSON; return the results."""
    from ebenv.outputs import writable_file, write_json

    args = parse_args(argv)
    if args.out:
        try:
            writable_file(args.out)  # before the benchmark, not after it
        except ValueError as exc:
            raise SystemExit(f"bench: error: --out: {exc}") from None
    results = run_all(args.sizes, args.vec_sizes, quick=args.quick)
    print(format_table(results))
    if args.out:
        write_json(args.out, results)
    return results


if __name__ == "__main__":
    main()
