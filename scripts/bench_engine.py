"""Engine throughput, synchronous against asynchronous, today's engine against a saved one.

Prints, in one run on one core, the median loop-periods per second of
``NetworkEngine.step(Threshold(1.0))`` for

* ``sync``: ``preset("paper_network")`` (M = 10, R = 5, synchronous);
* ``async5``: ``preset("async_five_loops")`` (M = 5, R = 2, T = 3);
* ``async10``: paper_network made asynchronous with a frame of T = 8 slots (M = 10, R = 5);

at N = 256, 1024, 4096, 16384 networks, with the ratios async / sync (same N) and
rate(16384) / rate(1024). With ``--before FILE`` (default ``/tmp/engine_before.py`` when it
exists) the engine saved in FILE runs in the same process (on today's helper modules) and each
row also shows the before/after ratio; ``--before git:REV`` runs the engine of git revision REV
on its own ``ebenv/core`` helper modules (e.g. ``--before git:HEAD`` against uncommitted work).

A loop-period is one loop closing one sampling period (M per network per frame).

Usage::

    python scripts/bench_engine.py [--sizes 256 1024 4096 16384] [--repeats 7] [--min-time 0.2]
                                   [--before /tmp/engine_before.py | --before git:REV | --before none]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import importlib  # noqa: E402
import importlib.util  # noqa: E402
import re  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from types import ModuleType  # noqa: E402

import numpy as np  # noqa: E402

import ebenv  # noqa: E402
from ebenv.config import NetworkConfig  # noqa: E402
from ebenv.core import engine as engine_now  # noqa: E402
from ebenv.triggers import Threshold  # noqa: E402

DEFAULT_BEFORE = Path("/tmp/engine_before.py")


def load_engine_file(path: Path) -> ModuleType:
    """Import an engine module saved as a file (e.g. ``git show HEAD:ebenv/core/engine.py``).

    Its helper modules (``ebenv.core.*``) are today's.
    """
    spec = importlib.util.spec_from_file_location("ebenv_engine_before", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def load_engine_revision(rev: str) -> ModuleType:
    """Import the engine of git revision ``rev`` together with its own ``ebenv/core`` helpers.

    Every ``ebenv/core/*.py`` of that commit is imported as a private package (its
    ``ebenv.core.`` imports redirected to it), so that the old engine runs on the blend, plant,
    timeline ... modules it was written against; the rest of ebenv is today's.
    """
    root = Path(__file__).resolve().parent.parent
    package = "ebenv_core_" + re.sub(r"\W", "_", rev)
    names = subprocess.run(
        ["git", "ls-tree", "--name-only", f"{rev}:ebenv/core"], cwd=root, check=True, capture_output=True, text=True
    ).stdout.split()
    out = Path(tempfile.mkdtemp(prefix="bench_engine_")) / package
    out.mkdir()
    for name in names:
        if name.endswith(".py"):
            text = subprocess.run(
                ["git", "show", f"{rev}:ebenv/core/{name}"], cwd=root, check=True, capture_output=True, text=True
            ).stdout
            (out / name).write_text(re.sub(r"\bebenv\.core\b", package, text))
    sys.path.insert(0, str(out.parent))
    return importlib.import_module(f"{package}.engine")


def load_engine(source: str) -> ModuleType:
    """An engine to compare with: a saved engine file, or ``git:REV`` (see :func:`load_engine_revision`)."""
    if source.startswith("git:"):
        return load_engine_revision(source[4:])
    return load_engine_file(Path(source))


def configs() -> dict[str, NetworkConfig]:
    """The benchmarked networks by name."""
    paper = ebenv.preset("paper_network")
    async10 = dataclasses.replace(paper, channel=dataclasses.replace(paper.channel, T=8))
    return {"sync": paper, "async5": ebenv.preset("async_five_loops"), "async10": async10}


def make_step(module: ModuleType, config: NetworkConfig, n: int) -> Callable[[], object]:
    """A warmed-up ``step(Threshold(1.0))`` of a fresh engine of ``module``."""
    engine = module.NetworkEngine(config, n, seed=0)
    trigger = Threshold(1.0)
    step: Callable[[], object] = lambda: engine.step(trigger)  # noqa: E731
    for _ in range(3):
        step()
    return step


def timed(step: Callable[[], object], units: int, min_time: float) -> float:
    """Loop-periods per second of one timed run of at least ``min_time`` seconds."""
    calls, t0 = 0, time.perf_counter()
    while True:
        step()
        calls += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= min_time:
            return calls * units / elapsed


def rates(cases: dict[tuple[str, str, int], tuple[Callable[[], object], int]], repeats: int, min_time: float) -> dict:
    """Median rate per case; the repeats are interleaved over the cases (round robin), so that
    a change in machine load hits every case alike and same-run ratios stay meaningful."""
    samples: dict[tuple[str, str, int], list[float]] = {key: [] for key in cases}
    for _ in range(repeats):
        for key, (step, units) in cases.items():
            samples[key].append(timed(step, units, min_time))
    return {key: statistics.median(vals) for key, vals in samples.items()}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 1024, 4096, 16384])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--min-time", type=float, default=0.2)
    parser.add_argument("--before", default=str(DEFAULT_BEFORE) if DEFAULT_BEFORE.exists() else "none")
    args = parser.parse_args(argv)
    engines = {"now": engine_now}
    if args.before != "none":
        engines["before"] = load_engine(args.before)
    cfgs = configs()
    results: dict[tuple[str, str, int], float] = {}
    for n in args.sizes:  # interleaved per N (bounded memory), every engine and network together
        cases = {
            (label, name, n): (make_step(module, cfg, n), n * cfg.M)
            for name, cfg in cfgs.items()
            for label, module in engines.items()
        }
        results.update(rates(cases, args.repeats, args.min_time))
    print(f"numpy {np.__version__}, loop-periods/s (median of {args.repeats} x {args.min_time} s), Threshold(1.0)")
    head = f"{'engine':7} {'N':>6} " + " ".join(f"{k:>10}" for k in cfgs) + "  async5/sync async10/sync"
    print(head)
    for label in engines:
        for n in args.sizes:
            vals = [results[(label, k, n)] for k in cfgs]
            r5 = results[(label, "async5", n)] / results[(label, "sync", n)]
            r10 = results[(label, "async10", n)] / results[(label, "sync", n)]
            print(f"{label:7} {n:>6} " + " ".join(f"{v:10.3e}" for v in vals) + f"  {r5:11.3f} {r10:12.3f}")
    if 1024 in args.sizes and 16384 in args.sizes:
        for label in engines:
            ratios = ", ".join(f"{k} {results[(label, k, 16384)] / results[(label, k, 1024)]:.3f}" for k in cfgs)
            print(f"{label}: rate(16384) / rate(1024): {ratios}")
    if "before" in engines:
        print("now / before:")
        for n in args.sizes:
            ratios = "  ".join(f"{k} {results[('now', k, n)] / results[('before', k, n)]:6.2f}" for k in cfgs)
            print(f"  N = {n:>6}: {ratios}")


if __name__ == "__main__":
    main()
