"""Reliability and LQG cost versus the threshold: analysis (lines) against simulation (points).

For every preset, the analysis runs from the threshold alone on a fine grid of thresholds in
[0, 8] (default contention model, plus the paper's per-stage Bianchi model as a dashed line
for synchronous networks); the simulation runs on a coarser grid and is drawn as points with
95% confidence bars. The script also prints, as a markdown table, the deviations at the
simulated points (reliability, LQG cost, and the worst busy probability when the analysis is
fed the simulator's measured event probabilities).

    python scripts/analysis_curves.py                      # all presets -> results/analysis_curves.png
    python scripts/analysis_curves.py --presets paper_network --points 30 --sim-points 5
    python scripts/analysis_curves.py --no-plot            # only the table
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

# single-threaded BLAS: the analysis solves many small systems, for which OpenBLAS threads on a
# busy machine are slower by orders of magnitude (set before numpy is imported)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import ebenv  # noqa: E402
from ebenv.analysis import analyze  # noqa: E402
from ebenv.outputs import atomic_path  # noqa: E402
from ebenv.sweep import threshold_sweep  # noqa: E402
from ebenv.triggers import Threshold  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--presets", nargs="*", default=ebenv.presets())
    ap.add_argument("--points", type=int, default=50, help="analysis thresholds in [0, 8]")
    ap.add_argument("--sim-points", type=int, default=9, help="simulated thresholds in [0, 8]")
    ap.add_argument("--networks", type=int, default=256)
    ap.add_argument("--periods", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--out", default="results/analysis_curves.png")
    ap.add_argument("--no-plot", action="store_true")
    args = ap.parse_args()

    deltas = np.linspace(0.0, 8.0, args.points)
    sim_deltas = np.linspace(0.0, 8.0, args.sim_points)
    curves: dict[str, dict[str, np.ndarray]] = {}
    rows = []
    for name in args.presets:
        cfg = ebenv.preset(name)
        t0 = time.perf_counter()
        sw = threshold_sweep(
            cfg, sim_deltas, analysis_deltas=deltas, n_networks=args.networks, n_periods=args.periods, seed=args.seed
        )
        data = {
            "delta": deltas,
            "rel": np.array([a["reliability"] for a in sw.analysis]),
            "cost": np.array([a["lqg_cost"] for a in sw.analysis]),
        }
        models = ["auto", "bianchi"] if cfg.channel.synchronous else ["auto"]
        if cfg.channel.synchronous:
            bi = [analyze(cfg, trigger=Threshold(float(d)), contention="bianchi") for d in deltas]
            data["rel_bianchi"] = np.array([a.reliability for a in bi])
            data["cost_bianchi"] = np.array([a.lqg_cost for a in bi])
        for d, s in zip(sim_deltas, sw.results, strict=True):
            for model in models:
                a = analyze(cfg, trigger=Threshold(float(d)), contention=model)
                fed = analyze(cfg, event_probs=s.event_prob, contention=model)
                rows.append(
                    (
                        name,
                        float(d),
                        s.reliability,
                        s.ci["reliability"],
                        a.reliability - s.reliability,
                        a.lqg_cost / s.lqg_cost - 1.0,
                        float(np.max(np.abs(fed.busy_prob - s.busy_prob))),
                        a.extra["contention"],
                    )
                )
        data["sim_delta"] = sim_deltas
        for key, stat in (("sim_rel", "reliability"), ("sim_cost", "lqg_cost")):
            data[key] = np.array([p[stat] for p in sw.simulation])
            data[f"{key}_ci"] = np.array([p[f"{stat}_ci"] for p in sw.simulation])
        curves[name] = data
        took = time.perf_counter() - t0
        print(f"{name}: {args.points} analysed and {args.sim_points} simulated thresholds in {took:.1f} s")

    print()
    print("| preset | Delta | sim reliability (95% CI) | analysis - sim | LQG rel. error | worst busy gap | model |")
    print("|---|---|---|---|---|---|---|")
    for name, d, rel, ci, drel, dcost, dbusy, model in rows:
        print(f"| {name} | {d:.1f} | {rel:.4f} +- {ci:.4f} | {drel:+.4f} | {dcost:+.2%} | {dbusy:.4f} | {model} |")

    if args.no_plot:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(curves)
    fig, axes = plt.subplots(2, n, figsize=(4.2 * n, 6.5), squeeze=False)
    for col, (name, data) in enumerate(curves.items()):
        ax = axes[0, col]
        ax.plot(data["delta"], data["rel"], "-", color="C0", label="analysis")
        if "rel_bianchi" in data:
            ax.plot(data["delta"], data["rel_bianchi"], "--", color="C2", label="analysis (Bianchi per stage)")
        ax.errorbar(
            data["sim_delta"],
            data["sim_rel"],
            yerr=data["sim_rel_ci"],
            fmt="o",
            color="C1",
            ms=4,
            capsize=3,
            label="simulation (95% CI)",
        )
        ax.set_title(name)
        ax.set_xlabel("threshold Delta")
        ax.set_ylabel("reliability P(delta = 1)")
        ax.grid(alpha=0.3)
        ax = axes[1, col]
        ax.plot(data["delta"], data["cost"], "-", color="C0", label="analysis")
        if "cost_bianchi" in data:
            ax.plot(data["delta"], data["cost_bianchi"], "--", color="C2", label="analysis (Bianchi per stage)")
        ax.errorbar(
            data["sim_delta"],
            data["sim_cost"],
            yerr=data["sim_cost_ci"],
            fmt="o",
            color="C1",
            ms=4,
            capsize=3,
            label="simulation (95% CI)",
        )
        ax.set_xlabel("threshold Delta")
        ax.set_ylabel("LQG cost (mean stage cost)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=120)
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
