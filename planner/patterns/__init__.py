"""Search patterns a crew would fly, as certified plans."""

from __future__ import annotations

from planner.patterns.lawnmower import lawnmower, sample_polyline

__all__ = ["lawnmower", "sample_polyline"]
