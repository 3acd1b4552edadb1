"""PNG pictures: the plan (drawn by ``planner.evaluation.render``) and the probability map.

Rendering holds a lock: matplotlib's state is not thread-safe and the API serves
requests from a thread pool.
"""

from __future__ import annotations

import io
import threading
from typing import Any

import numpy as np

_lock = threading.Lock()


def plan_png(mission: dict[str, Any], plan: dict[str, Any]) -> bytes:
    """The plan's picture as PNG bytes, drawn by ``planner.evaluation.render.render_plan_png``."""
    from planner import PlanFile, parse_mission, render_plan_png

    parsed = parse_mission(mission)
    plan_file = PlanFile.model_validate(plan)
    with _lock:
        return render_plan_png(parsed, plan_file)


def map_png(
    values: np.ndarray,
    *,
    extent_m: tuple[float, float, float, float],
    peak_m: tuple[float, float],
    title: str,
    path_m: np.ndarray | None = None,
    circles: np.ndarray | None = None,
    polygons: tuple[np.ndarray, ...] = (),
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
            ax.plot(path_m[:, 0], path_m[:, 1], color="orange", linewidth=1.0, label="scans")
        ax.plot([peak_m[0]], [peak_m[1]], marker="x", color="red", markersize=10, label="peak")
        ax.set_xlabel("x east (m)")
        ax.set_ylabel("y north (m)")
        ax.set_title(title)
        ax.legend(loc="upper left", fontsize=8)
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        return buf.getvalue()
