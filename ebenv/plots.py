"""The figure every comparison shares: reliability and LQG cost against the threshold Delta,
the analysis as a line and the simulation as points with 95% confidence bars."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

__all__ = ["threshold_panels", "threshold_point"]


def threshold_point(delta: float, res: Any) -> dict[str, float]:
    """One simulated point of a threshold sweep from a :class:`~ebenv.simulate.SimulationResult`."""
    return {
        "delta": float(delta),
        "reliability": res.reliability,
        "reliability_ci": res.ci["reliability"],
        "lqg_cost": res.lqg_cost,
        "lqg_cost_ci": res.ci["lqg_cost"],
    }


def threshold_panels(
    sim: Sequence[dict[str, float]],
    analysis: Sequence[dict[str, float]] = (),
    title: str = "",
    *,
    label: str = "",
    log_cost: bool = False,
    figsize: tuple[float, float] = (10.5, 4.0),
) -> tuple[Any, Any, Any]:
    """Two panels, reliability (left) and LQG cost (right), against Delta.

    Args:
        sim: simulated points (``delta``, ``reliability``, ``reliability_ci``, ``lqg_cost``,
            ``lqg_cost_ci``), drawn with their confidence bars.
        analysis: analytic points (``delta``, ``reliability``, ``lqg_cost``), drawn as lines.
        title: the figure's title.
        label: prefix of the legend entries (e.g. ``"threshold, "``).
        log_cost: logarithmic cost axis.

    Returns ``(figure, reliability axes, cost axes)``; save it with
    :meth:`ebenv.outputs.ResultSet.save_figure` (with the other files of its result).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_rel, ax_cost) = plt.subplots(1, 2, figsize=figsize)
    for ax, key, ylabel in (
        (ax_rel, "reliability", "reliability P(delta = 1)"),
        (ax_cost, "lqg_cost", "LQG cost per loop (mean stage cost)"),
    ):
        if analysis:
            ax.plot([a["delta"] for a in analysis], [a[key] for a in analysis], "-", label=f"{label}analysis")
        ax.errorbar(
            [s["delta"] for s in sim],
            [s[key] for s in sim],
            yerr=[s[f"{key}_ci"] for s in sim],
            fmt="o",
            ms=4,
            capsize=3,
            label=f"{label}simulation (95% CI)",
        )
        ax.set_xlabel("threshold Delta")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    if log_cost:
        ax_cost.set_yscale("log")
    if title:
        fig.suptitle(title, fontsize=10)
    return fig, ax_rel, ax_cost
