"""Issue 17, "wrong numbers" and "messages" cases 5-10, 14 and 18-21 (docs/reliability.md,
"Audit 3: numbers, checks and messages"). Each test failed on the code before its fix."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import pytest

from ebenv.analysis import analyze
from ebenv.config import ChannelConfig, LoopConfig, NetworkConfig
from ebenv.triggers import EventProbability, Never, Threshold

# --------------------------------------------------------------------------- case 5


@pytest.mark.parametrize("W", [1e-12, 1e-6, 1e-3])
@pytest.mark.parametrize("F", [1, 2, 3])
def test_case5_threshold_out_of_reach_is_open_loop(W, F):
    """A = 1 with a threshold the noise never reaches: no event ever, so the random walk is
    unstable with an infinite cost (was stable=True, cost 1.57e13 W at F = 3)."""
    cfg = NetworkConfig((LoopConfig(A=1.0, B=1.0, W=W),) * 2, ChannelConfig(R=2, p_alpha=0.3), memory=F)
    res = analyze(cfg, trigger=Threshold(1.0))
    coin = analyze(cfg, trigger=EventProbability([0.0] * (F + 1)))
    assert res.stable is False and coin.stable is False
    assert res.lqg_cost == math.inf and coin.lqg_cost == math.inf
    assert "lambda_F = 1" in res.stability_reason_per_loop[0]


@pytest.mark.parametrize("F", [1, 2, 3])
def test_case5_stable_plant_out_of_reach_costs_the_open_loop_variance(F):
    """A = 0.9, the same unreachable threshold: the open-loop variance, as Never() gives."""
    cfg = NetworkConfig((LoopConfig(A=0.9, B=1.0, W=1e-6),) * 2, ChannelConfig(R=2, p_alpha=0.3), memory=F)
    res = analyze(cfg, trigger=Threshold(1.0))
    never = analyze(cfg, trigger=Never())
    assert res.stable is True
    assert res.lqg_cost == pytest.approx(never.lqg_cost, rel=1e-9)


# --------------------------------------------------------------------------- case 6


def _analyze_json(preset: str, threads: int) -> bytes:
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[var] = str(threads)
    cmd = [sys.executable, "-m", "ebenv.cli", "analyze", "--preset", preset, "--json"]
    proc = subprocess.run(cmd, capture_output=True, env=env, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr.decode()
    return proc.stdout


@pytest.mark.parametrize("preset", ["paper_network", "two_loops_unsaturated", "async_five_loops", "mixed_plants"])
def test_case6_analysis_does_not_depend_on_the_blas_threads(preset):
    """``ebenv analyze --json`` byte for byte with one and with two BLAS threads (the suite's
    conftest sets one thread: these subprocesses set their own)."""
    assert _analyze_json(preset, 2) == _analyze_json(preset, 1)


def test_case6_the_limit_is_lifted_afterwards():
    from threadpoolctl import threadpool_info

    from ebenv.threads import one_blas_thread

    before = [d["num_threads"] for d in threadpool_info()]
    with one_blas_thread(), one_blas_thread():
        assert all(d["num_threads"] == 1 for d in threadpool_info())
    assert [d["num_threads"] for d in threadpool_info()] == before
