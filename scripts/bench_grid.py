"""Pool overhead per point and the speed-up of a 32-point Monte-Carlo grid (serial vs 2 workers).

Usage: ``python scripts/bench_grid.py NETWORKS PERIODS`` (docs/scaling.md used 256 2000 and
64 1000), on an otherwise idle machine: a busy core makes 2 workers slower than one.
"""

import sys
import time

import ebenv
from ebenv.grid import _check_axes, _checked_settings, _run_pool, _tasks, grid


def noop_chunk(tasks):
    """A job that does no work: what is left is the pool's own cost per point."""
    return [(t.key, {}) for t in tasks]


def main():
    base = ebenv.preset("paper_network")
    n_networks, n_periods = int(sys.argv[1]), int(sys.argv[2])
    # scheduling cost per point: 2000 no-op points through grid's own pool loop (2 workers)
    settings = _checked_settings(base, "simulation", n_networks, n_periods, 100, 0, 1.0, "auto", ("delta",))
    tasks = _tasks(base, _check_axes({"seed": list(range(2000))}), settings)
    t0 = time.perf_counter()
    next(iter(_run_pool(tasks[:2], 2, "simulation", noop_chunk)))
    start = time.perf_counter() - t0
    t0 = time.perf_counter()
    n = sum(1 for _ in _run_pool(tasks, 2, "simulation", noop_chunk))
    total = time.perf_counter() - t0
    print(
        f"pool start with 2 spawned workers: {start:.2f} s; 2000 no-op points {total:.2f} s "
        f"(start included): {(total - start) / n * 1e3:.2f} ms per point after start"
    )

    axes = {"M": [5, 10, 20, 40], "delta": [0, 1, 2, 3, 4, 5, 6, 7]}
    budget = dict(n_networks=n_networks, n_periods=n_periods, burn_in=100, seed=0, method="simulation")
    t0 = time.perf_counter()
    serial = grid(base, axes, workers=1, **budget)
    ts = time.perf_counter() - t0
    t0 = time.perf_counter()
    pooled = grid(base, axes, workers=2, **budget)
    tp = time.perf_counter() - t0
    assert pooled.rows == serial.rows
    print(
        f"32 points, {n_networks} networks x {n_periods} periods: serial {ts:.1f} s, 2 workers {tp:.1f} s "
        f"(pool start included), speed-up {ts / tp:.2f}x; rows identical"
    )


if __name__ == "__main__":
    main()
