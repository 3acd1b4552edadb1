"""PNG pictures: the plan (drawn by ``planner.render``) and the probability map.

Rendering holds a lock: matplotlib's state is not thread-safe and the API serves
requests from a thread pool.
"""

from __future__ import annotations

import io
import tempfile
import threading
from pathlib import Path
from typing import Any

import numpy as np

_lock = threading.Lock()


def plan_png(mission: dict[str, Any], plan: dict[str, Any]) -> bytes:
    """The plan's picture as PNG bytes: ``planner.render.render_plan_png`` when the planner
    has it, else :func:`_plan_png_own` (the trajectory over the prior and the obstacles)."""
    from planner.mission import parse_mission
    from planner.planfile import PlanFile

    parsed = parse_mission(mission)
    plan_file = PlanFile.model_validate(plan)
    try:
        from planner.render import render_plan_png
    except ImportError:
        return _plan_png_own(parsed, plan_file)
    with _lock, tempfile.TemporaryDirectory(prefix="gcs-plan-") as tmp:
        path = Path(tmp) / "plan.png"
        render_plan_png(parsed, plan_file, path)
        return path.read_bytes()


def _plan_png_own(mission: Any, plan: Any) -> bytes:
    from gcs.api.mapping import mission_grid, mission_obstacles, prior_map

    grid = mission_grid(mission)
    obstacles = mission_obstacles(mission)
    prior = prior_map(mission, grid, obstacles.free_mask(grid))
    traj = plan.trajectory()
    path = traj.position(np.linspace(0.0, traj.duration_s, 301))
    cert = plan.certificate
    title = (f"{plan.mission}: J = {plan.objective:.3f}, " if plan.objective is not None else f"{plan.mission}: ") + (
        f"v <= {cert.speed_max_m_s:.1f} m/s, {'feasible' if plan.feasible else 'INFEASIBLE'}")
    return map_png(prior, extent_m=(grid.x_min_m, grid.x_max_m, grid.y_min_m, grid.y_max_m),
                   peak_m=tuple(path[-1]), path_m=path, circles=mission.circles(),
                   polygons=mission.polygons(), title=title, path_label="plan", peak_label="end")


def map_png(
    values: np.ndarray,
    *,
    extent_m: tuple[float, float, float, float],
    peak_m: tuple[float, float],
    title: str,
    path_m: np.ndarray | None = None,
    circles: np.ndarray | None = None,
    polygons: tuple[np.ndarray, ...] = (),
    path_label: str = "scans",
    peak_label: str = "peak",
) -> bytes:
    """The probability map ``values (n, n)`` (y rows) as PNG bytes.

    ``extent_m`` is ``(x_min, x_max, y_min, y_max)``; ``path_m (k, 2)`` the scan poses;
    ``circles (k, 3)`` and ``polygons`` the obstacles, drawn as outlines.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Polygon

    with _lock:
        fig = Figure(figsize=(6.0, 5.2), dpi=100)
        FigureCanvasAgg(fig)
        ax = fig.add_subplot(1, 1, 1)
        image = ax.imshow(values, origin="lower", extent=extent_m, cmap="viridis", interpolation="nearest")
        fig.colorbar(image, ax=ax, label="probability")
        for cx, cy, r in (circles if circles is not None else np.zeros((0, 3))):
            ax.add_patch(Circle((cx, cy), r, fill=False, edgecolor="white", linewidth=1.2))
        for poly in polygons:
            ax.add_patch(Polygon(poly, closed=True, fill=False, edgecolor="white", linewidth=1.2))
        if path_m is not None and len(path_m):
            ax.plot(path_m[:, 0], path_m[:, 1], color="orange", linewidth=1.0, label=path_label)
        ax.plot([peak_m[0]], [peak_m[1]], marker="x", color="red", markersize=10, label=peak_label)
        ax.set_xlabel("x east (m)")
        ax.set_ylabel("y north (m)")
        ax.set_title(title)
        ax.legend(loc="upper left", fontsize=8)
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        return buf.getvalue()
