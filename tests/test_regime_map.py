"""``scripts/regime_map.py``: the regime map's tables and figure from a policy sweep's rows."""

import importlib.util
import json
import math
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("regime_map", ROOT / "scripts" / "regime_map.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _row(M, A, loss, split, rr, split_ci=0.05):
    return {
        "M": M, "R": 2, "A": A, "p_loss": loss,
        "error_splitting_lqg_cost": split, "error_splitting_lqg_cost_ci": split_ci,
        "error_splitting_deliveries_per_period": 1.1,
        "round_robin_lqg_cost": rr, "round_robin_lqg_cost_ci": 0.05, "round_robin_deliveries_per_period": 2.0,
        "bound_lqg_cost": 1.0,
        "best_decentralized": "error-splitting" if split < rr else "round-robin",
        "best_decentralized_vs_round_robin": min(split, rr) / rr,
        "best_decentralized_vs_bound": min(split, rr),
        "best_event_triggered": "error-splitting" if math.isfinite(split) else None,
        "best_event_triggered_vs_round_robin": split / rr,
    }  # fmt: skip


ROWS = [_row(2, 0.9, 0.0, 1.5, 1.55), _row(8, 0.9, 0.0, 2.0, 1.5), _row(2, 1.05, 0.2, math.inf, 3.0)]


def test_tables_and_summary_say_who_wins_where():
    rm = _script()
    text = rm.tables(ROWS)
    assert "| p_loss | A | M/R | err. split. | round robin | bound | winner |" in text
    assert "error-splitting ~" in text  # 1.5 against 1.55, half-widths 0.05 each: within the CIs
    assert "| 0 | 0.9 | 4 | 2 ± 0.05 | 1.5 ± 0.05 | 1 | round-robin |" in text
    assert "inf" in text
    summary = rm.summary(ROWS)
    assert "event-triggered beats round robin at 1/2 points" in summary


def test_the_figure_is_drawn_from_a_sweep_folder(tmp_path):
    pytest.importorskip("matplotlib")
    rm = _script()
    (tmp_path / "sweep.json").write_text(
        json.dumps(
            {
                "rows": [
                    r | {"error_splitting_lqg_cost": "inf"} if not math.isfinite(r["error_splitting_lqg_cost"]) else r
                    for r in ROWS
                ]
            }
        )
    )
    assert rm.main([str(tmp_path), "--figure", str(tmp_path / "map.png")]) == 0
    assert (tmp_path / "map.png").stat().st_size > 10_000
