"""Search patterns a crew would fly, as certified plans.

- :mod:`planner.patterns.lawnmower`: the idealised boustrophedon (polyline, no turns), a reference;
- :mod:`planner.patterns.iamsar`: IAMSAR pattern geometry (parallel track, creeping line,
  expanding square, sector) over shapely regions;
- :mod:`planner.patterns.paths`: legs, turns, fillets and Dubins ways;
- :mod:`planner.patterns.compile`: C2 Bernstein segments of a path and their certificate;
- :mod:`planner.patterns.flight`: cruise speed, turn radius, the flown path of a layout;
- :mod:`planner.patterns.layouts`: the candidates of a pattern block, from the camera and the prior;
- :mod:`planner.patterns.graded`: graded parallel tracks, closer where the prior is dense (Koopman);
- :mod:`planner.patterns.plans`: choosing, compiling and scoring a pattern plan;
- :mod:`planner.patterns.team_split`: the likely area split between a team, and split-area lawnmowers.
"""

from __future__ import annotations

from planner.patterns import graded, iamsar, paths
from planner.patterns.compile import DEGREE, certify_pattern, compile_path, join_gaps
from planner.patterns.flight import PatternError
from planner.patterns.lawnmower import lawnmower, likely_box_lawnmower, sample_polyline
from planner.patterns.layouts import graded_layouts, likely_box, sweep_width_m
from planner.patterns.plans import (
           PatternPlan,
           best_pattern,
           compile_layout,
           path_value,
           pattern_plan,
           pieces_value,
)
from planner.patterns.team_split import (
    Regions,
    Split,
    SplitLawnmower,
    SplitLayout,
    split_lawnmowers,
    strip_masks,
    strip_patterns,
    team_regions,
)

__all__ = ["DEGREE", "PatternError", "PatternPlan", "Regions", "Split", "SplitLawnmower", "SplitLayout", "best_pattern", "certify_pattern", "compile_layout", "compile_path", "graded", "graded_layouts", "iamsar", "join_gaps", "lawnmower", "likely_box", "likely_box_lawnmower", "path_value", "paths", "pattern_plan", "pieces_value", "sample_polyline", "split_lawnmowers", "strip_masks", "strip_patterns", "sweep_width_m", "team_regions"]
