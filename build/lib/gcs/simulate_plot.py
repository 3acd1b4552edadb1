"""Picture of a Monte Carlo run (like the thesis's figures 5.8-5.11 and 5.15)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from planner import Mission, PlanFile

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from estimator.montecarlo import MonteCarloResult


def render_simulation_png(mission: Mission, plan: PlanFile, res: MonteCarloResult, miss_curve: np.ndarray,
                          target_xy: tuple[float, float] | None, path: str | Path) -> None:
    """Mean maps at three times, final peaks coloured by probability, detection over time."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Polygon

    a = mission.area
    extent = (a.x_min_m, a.x_max_m, a.y_min_m, a.y_max_m)
    fig = Figure(figsize=(13, 8), dpi=100)
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, 3)
    dense = plan.trajectory().position(np.linspace(0, plan.duration_s, 400))

    def decorate(ax: Axes) -> None:
        for o in mission.obstacles:
            if o.kind == "circle":
                ax.add_patch(Circle(o.center_m, o.radius_m, color="0.4"))
            else:
                ax.add_patch(Polygon(o.vertices_m, closed=True, color="0.4"))
        ax.plot(dense[:, 0], dense[:, 1], color="tab:red", lw=1.2)
        if target_xy is not None:
            ax.plot(*target_xy, "x", color="magenta", ms=10, mew=2)
        ax.set_xlim(extent[0], extent[1])
        ax.set_ylim(extent[2], extent[3])
        ax.set_aspect("equal")

    vmax = float(np.max(res.mean_maps))
    for i, (t, m) in enumerate(zip(res.snapshot_times_s, res.mean_maps, strict=True)):
        ax = fig.add_subplot(grid[0, i])
        img = ax.imshow(m, origin="lower", extent=extent, cmap="viridis", vmin=0, vmax=vmax)
        decorate(ax)
        ax.set_title(f"mean map over runs, t = {t:.1f} s", fontsize=9)
    fig.colorbar(img, ax=fig.axes[:3], fraction=0.02, pad=0.01, label="probability")
    ax = fig.add_subplot(grid[1, :2])
    rng = np.random.default_rng(0)  # jitter only for display, so coincident peaks stay visible
    pts = res.peak_positions_m + rng.uniform(-1.2, 1.2, size=res.peak_positions_m.shape)
    sc = ax.scatter(pts[:, 0], pts[:, 1], c=res.peak_probabilities, cmap="plasma", s=10, vmin=0, vmax=1)
    decorate(ax)
    fig.colorbar(sc, ax=ax, label="peak probability")
    ax.set_title(f"final peak of each of {res.runs} runs: {res.peak_on_target_share:.1%} on the target cell, "
                 f"{res.peak_within_one_cell_share:.1%} within one cell", fontsize=9)
    ax = fig.add_subplot(grid[1, 2])
    ax.plot(res.times_s, res.detection_curve, label="simulated: share of runs detected")
    ax.plot(res.times_s, 1.0 - miss_curve, "--", label="plan: 1 - J(t)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("probability of detection")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8)
    ax.set_title("detection over time", fontsize=9)
    fig.savefig(str(path), bbox_inches="tight")
