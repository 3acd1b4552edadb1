"""Picture of a campaign's result: detection share per (mission, planner) with its 95 % interval,
and the share of searches detected over time."""

from __future__ import annotations

from pathlib import Path
from typing import IO, Any


def render_campaign_png(result: dict[str, Any], path: str | Path | IO[bytes]) -> None:
    """Bars of the detected share (Wilson 95 % intervals) and the detection-over-time curves."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows = [r for r in result["rows"] if r["runs"]]
    fig = Figure(figsize=(12, 5), dpi=100)
    FigureCanvasAgg(fig)
    bars, curves = fig.subplots(1, 2)
    labels = [f"{r['mission']}\n{r['planner']}" for r in rows]
    shares = [r["detected_share"] for r in rows]
    low = [r["detected_share"] - r["detected_share_ci95"][0] for r in rows]
    high = [r["detected_share_ci95"][1] - r["detected_share"] for r in rows]
    bars.bar(range(len(rows)), shares, yerr=[low, high], capsize=4, color="tab:blue")
    bars.set_xticks(range(len(rows)), labels, fontsize=7, rotation=30, ha="right")
    bars.set_ylim(0, 1)
    bars.set_ylabel("share of searches detecting the target")
    bars.set_title(f"{result['name']}: {result['runs_per_cell']} runs x {len(result['seeds'])} seeds per bar",
                   fontsize=9)
    for r in rows:
        curves.plot(r["times_s"], r["detection_share_by_time"], label=f"{r['mission']}: {r['planner']}")
    curves.set_xlabel("time [s]")
    curves.set_ylabel("share detected by then")
    curves.set_ylim(0, 1)
    curves.legend(fontsize=7)
    curves.set_title("detection over time", fontsize=9)
    fig.savefig(path if not isinstance(path, Path) else str(path), bbox_inches="tight", format="png")
