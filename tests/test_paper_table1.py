"""The simulation column of the paper's Table 1 (Example 2, Delta = 1) comes out of the engine.

The paper's simulation numbers are themselves Monte-Carlo estimates given to four decimals;
our 95% confidence half-widths here are about 2e-4 (reliability) and 2e-3 (busy
probabilities). We accept |ours - paper| <= 0.003, which the memory F = 3 of the preset meets
(observed differences <= 0.002) while F = 2 and F = 4 miss the busy probabilities by > 0.01.
"""

import numpy as np
import pytest

import ebenv
from ebenv.triggers import Threshold

PAPER_SIM = {"reliability": 0.1840, "busy": [0.5937, 0.5655, 0.5367, 0.5076, 0.4778], "event": [0.3171, 0.5138]}
TOL = 0.003


def run(memory):
    cfg = ebenv.preset("paper_network").replace(memory=memory)
    return ebenv.simulate(cfg, Threshold(1.0), n_networks=512, n_periods=2000, seed=2024, memory_bins=1)


def distance(res):
    return max(
        abs(res.reliability - PAPER_SIM["reliability"]),
        *np.abs(res.busy_prob - PAPER_SIM["busy"]),
        *np.abs(res.event_prob - PAPER_SIM["event"]),
    )


def test_preset_memory_reproduces_table1_simulation_column():
    assert ebenv.preset("paper_network").memory == 3
    res = run(3)
    assert res.ci["reliability"] < 1e-3 and np.all(res.ci["busy_prob"] < 2e-3)
    assert res.reliability == pytest.approx(PAPER_SIM["reliability"], abs=TOL)
    np.testing.assert_allclose(res.busy_prob, PAPER_SIM["busy"], atol=TOL)
    np.testing.assert_allclose(res.event_prob, PAPER_SIM["event"], atol=TOL)


@pytest.mark.parametrize("memory", [2, 4])
def test_neighbouring_memories_do_not(memory):
    assert distance(run(memory)) > 0.01
