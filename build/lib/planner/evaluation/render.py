"""Pictures of a plan: area, obstacles, prior map, trajectory, control points, camera footprints."""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from planner.formats.mission import Mission
from planner.formats.planfile import PlanFile
from planner.program.context import build_context

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def render_plan_png(mission: Mission, plan: PlanFile, path: str | Path | None = None, *, map_values: np.ndarray | None = None) -> bytes:
    """Draw the plan over its mission; write PNG to ``path`` if given and return the bytes.

    ``map_values`` ``(n, n)`` replaces the prior as the background (e.g. a
    posterior map). Uses matplotlib's object API (no pyplot global state).
    """
    fig = plan_figure(mission, plan, map_values=map_values)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    data = buf.getvalue()
    if path is not None:
        Path(path).write_bytes(data)
    return data


def plan_figure(mission: Mission, plan: PlanFile, *, map_values: np.ndarray | None = None) -> Figure:
    """The figure :func:`render_plan_png` draws: one axes, metres equal on both axes.

    The figure's shape follows the area's, so a 2 km x 1 km area fills a wide
    figure instead of a small band of a square one.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Polygon, Wedge

    ctx = build_context(mission)
    traj = plan.trajectory()
    x0, x1, y0, y1 = ctx.area
    aspect = (y1 - y0) / (x1 - x0)
    width_in = 7.5 if aspect <= 1.0 else max(4.5, 7.0 / aspect + 1.5)
    fig = Figure(figsize=(width_in, min(9.0, max(3.5, (width_in - 1.5) * aspect + 1.2))), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    background = map_values if map_values is not None else ctx.prior
    if background is not None:
        img = ax.imshow(np.asarray(background), origin="lower", extent=(x0, x1, y0, y1), cmap="viridis", interpolation="nearest")
        fig.colorbar(img, ax=ax, fraction=0.046, pad=0.04, shrink=min(1.0, max(0.45, aspect)),
                     label="target probability per cell")
    for o in mission.obstacles:
        if o.kind == "circle":
            ax.add_patch(Circle(o.center_m, o.radius_m, color="0.35", zorder=3))
            ax.add_patch(Circle(o.center_m, o.radius_m + mission.safety_distance_m, fill=False, ls="--", color="0.35", zorder=3))
        else:
            ax.add_patch(Polygon(o.vertices_m, closed=True, color="0.35", zorder=3))
    area = mission.area
    if area.kind == "polygon":  # a polygon area: its outline and holes over the bounding-box grid
        for ring in (area.vertices_m, *area.holes_m):
            ax.add_patch(Polygon(ring, closed=True, fill=False, color="white", lw=1.2, zorder=3))
    t = np.linspace(0.0, plan.duration_s, mission.planner.time_samples)
    pos = traj.position(t)
    psi = traj.heading_psi(t)
    s = mission.sensor
    for k in range(0, len(t), max(1, len(t) // 20)):
        centre_deg = math.degrees(psi[k])
        ax.add_patch(Wedge(pos[k], s.range_max_m, centre_deg - s.fov_deg / 2, centre_deg + s.fov_deg / 2,
                           width=s.range_max_m - s.range_min_m, color="tab:orange", alpha=0.18, zorder=4))
    dense = traj.position(np.linspace(0.0, plan.duration_s, 600))
    ax.plot(dense[:, 0], dense[:, 1], color="tab:red", lw=2.2, zorder=5, label="trajectory")
    cp = plan.all_control_points()
    ax.plot(cp[:, 0], cp[:, 1], "o--", color="white", mec="black", ms=5, lw=0.8, zorder=6, label="control points")
    ax.plot(*mission.start.position_m, "^", color="tab:green", ms=11, mec="black", zorder=7, label="start")
    if mission.goal is not None:
        ax.plot(*mission.goal.position_m, "s", color="tab:blue", ms=10, mec="black", zorder=7, label="goal")
    ax.set_xlim(min(x0, cp[:, 0].min()) - 5, max(x1, cp[:, 0].max()) + 5)
    ax.set_ylim(min(y0, cp[:, 1].min()) - 5, max(y1, cp[:, 1].max()) + 5)
    ax.add_patch(Polygon([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], fill=False, color="black", lw=1))
    ax.set_aspect("equal")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    c = plan.certificate
    status = "certified feasible" if plan.feasible else "NOT feasible"
    j = f"J = {plan.objective:.4f}" if plan.objective is not None else ""
    turn = f", |omega| <= {c.turn_rate_max_deg_s:.1f} deg/s" if c.turn_rate_max_deg_s is not None else ""
    clear = f", clearance >= {c.clearance_min_m:.2f} m" if c.clearance_min_m is not None else ""
    ax.set_title(f"{plan.mission}: {_curve_text(plan)}, {plan.duration_s:.1f} s, {j}\n"
                 f"{status}: v in [{c.speed_min_m_s:.1f}, {c.speed_max_m_s:.1f}] m/s{turn}{clear}", fontsize=9)
    ax.legend(loc="lower right", fontsize=8, framealpha=0.8)
    return fig


def _curve_text(plan: PlanFile) -> str:
    if plan.segments is None:
        return f"degree {plan.degree}"
    return f"{len(plan.segments)} segments of degree {plan.max_degree}"
