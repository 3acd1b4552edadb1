"""How far below the split-area lawnmowers a team could go: idealised variants and lossless covers, 1-4 vehicles.

Run from the repository root::

    .venv/bin/python -m benchmarks.bench_team_ceiling [--sizes 1,2,3,4]

On the 1 km² wide team mission (``gcs/scenarios/team/team-3-wide-1km-beta-10min.json``, a team of V as in
``bench_team``) every figure is J where the grid resolves the cameras (5 m nodes and 5 m between samples,
``planner.program.resolved_miss``) over the idealised split-area lawnmowers' J there (``split res``, the
reference of ``bench_team``'s ``res ratio``). Each column keeps one of the survey's losses and drops others:

- ``level set``: the idealised lawnmowers (instant turns, the transit from the start, at v_max) with every
  lane cut to the cells holding the likeliest 65-85 % of the prior instead of their bounding box, the lanes
  shared out in contiguous groups of equal length;
- ``slower``: the split layouts flown slower where the prior is higher (``v_max (f / f_q)^-beta``, at least
  0.3 v_max): effort graded along the lanes, with no more ripple between them;
- ``uniform``, ``two-level``, ``Koopman``: lossless covers, no turns, transit or ripple between lanes: the
  team's whole lane length (V v_max t_f metres, each worth the camera's lateral exposure integral) spread
  evenly over the best level set of the prior, over two nested level sets, and as Koopman's optimum
  (on 10 m nodes);
- ``reach``: ``planner.evaluation.reach_bound``, a lower bound on the J of every flight of the team.

A flyable plan keeps the turns, the transit and the ripple that the lossless covers drop; the goal of
issue 19 (team J <= 0.9 x the split lawnmowers) asks a flyable team to come within a few per cent of
``two-level``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.interpolate import RegularGridInterpolator
from scipy.optimize import brentq

from benchmarks.bench_team import ROOT, team_of
from planner.evaluation import Polyline, reach_bound
from planner.formats import Mission, parse_mission
from planner.patterns import graded, iamsar, split_lawnmowers
from planner.program import build_context, resolution, resolved_miss, resolved_mission

MISSION = ROOT / "gcs" / "scenarios" / "team" / "team-3-wide-1km-beta-10min.json"
LEVELS = (0.65, 0.75, 0.85)  # level sets tried for the lanes cut to them (mass fractions)
LANE_FACTORS = (0.75, 1.0)  # lane spacings, in camera half widths
SLOW_LAYOUTS = 16  # the best split layouts flown slower where likelier
SLOW_PROFILES = tuple(itertools.product((0.25, 0.5, 1.0), (0.7, 0.85, 0.95)))  # (beta, quantile of f)
SLOW_MIN = 0.3  # of v_max


class VariableSpeed:
    """A polyline flown at ``speed_of(points)`` m/s (instant turns), stopping at its end."""

    def __init__(self, path_m: np.ndarray, speed_of: Callable[[np.ndarray], np.ndarray], step_m: float = 2.0) -> None:
        pts = [path_m[:1]]
        for a, b in zip(path_m[:-1], path_m[1:], strict=True):  # a loop over the legs, each cut into short steps
            k = max(int(np.hypot(*(b - a)) / step_m), 1)
            pts.append(a + (b - a) * (np.arange(1, k + 1) / k)[:, None])
        self.points = np.concatenate(pts)
        legs = np.diff(self.points, axis=0)
        lengths = np.hypot(legs[:, 0], legs[:, 1])
        keep = lengths > 1e-9
        self.points = np.concatenate([self.points[:1], self.points[1:][keep]])
        legs, lengths = legs[keep], lengths[keep]
        self.times = np.concatenate([[0.0], np.cumsum(lengths / speed_of(self.points[:-1] + 0.5 * legs))])
        self.psi = np.arctan2(legs[:, 1], legs[:, 0])

    def position(self, t_s: np.ndarray) -> np.ndarray:
        t = np.clip(t_s, 0.0, self.times[-1])
        return np.column_stack([np.interp(t, self.times, self.points[:, 0]), np.interp(t, self.times, self.points[:, 1])])

    def heading_psi(self, t_s: np.ndarray) -> np.ndarray:
        return self.psi[np.clip(np.searchsorted(self.times, t_s, side="right") - 1, 0, len(self.psi) - 1)]


def half_width_m(m: Mission) -> float:
    s = m.sensor
    return s.range_max_m * (math.sin(math.radians(s.fov_deg) / 2) if s.fov_deg < 180 else 1.0)


def serpentine(lanes: list[tuple[float, float, float]], axis: int, start: np.ndarray) -> np.ndarray:
    """Lanes ``(offset, u0, u1)`` (u along ``axis``) flown in order, from the end nearer ``start``: ``(k, 2)``."""
    def point(o: float, u: float) -> np.ndarray:
        p = np.zeros(2)
        p[axis], p[1 - axis] = u, o
        return p
    best: tuple[float, list[np.ndarray]] | None = None
    for seq in (lanes, lanes[::-1]):
        for flip in (False, True):
            pts, forward = [start], not flip
            for o, u0, u1 in seq:  # a loop over the lanes
                a, b = point(o, u0), point(o, u1)
                pts += [a, b] if forward else [b, a]
                forward = not forward
            gap = float(np.hypot(*(pts[1] - start)))
            if best is None or gap < best[0]:
                best = (gap, pts)
    assert best is not None
    return np.array(best[1])


def level_set_team(mission: Mission, starts: list[np.ndarray], cells: np.ndarray, f: np.ndarray, cell_m: float,
                   fraction: float, factor: float, axis: int) -> list[np.ndarray]:
    """Every vehicle's polyline: lanes along ``axis`` cut to the likeliest ``fraction`` level set, in groups."""
    members = mission.members()
    order = np.argsort(f)[::-1]
    inside = cells[order[: int(np.searchsorted(np.cumsum(f[order]), fraction)) + 1]]
    across = 1 - axis
    spacing = factor * half_width_m(members[0])
    lo, hi = inside[:, across].min() - cell_m / 2, inside[:, across].max() + cell_m / 2
    count = max(round((hi - lo) / spacing), 1)
    lanes = []
    for o in lo + (np.arange(count) + 0.5) * (hi - lo) / count:  # a loop over the lanes
        near = inside[np.abs(inside[:, across] - o) <= cell_m / 2 + 1e-9]
        if len(near):
            lanes.append((float(o), float(near[:, axis].min()), float(near[:, axis].max())))
    size = len(members)
    cum = np.cumsum([u1 - u0 for _, u0, u1 in lanes])
    cuts = [0, *(int(np.searchsorted(cum, cum[-1] * k / size)) for k in range(1, size)), len(lanes)]
    by_start = np.argsort([s[across] for s in starts], kind="stable")
    paths: list[np.ndarray] = [np.zeros((0, 2))] * size
    for g, v in enumerate(by_start):
        paths[int(v)] = serpentine(lanes[cuts[g]:cuts[g + 1]], axis, starts[int(v)])
    return paths


def lossless(f: np.ndarray, effort: float) -> tuple[float, float, float]:
    """J of the lossless covers of ``effort`` (summed exposure over the nodes): uniform, two-level, Koopman."""
    fs = np.sort(f[f > 0])[::-1]
    cm = np.cumsum(fs)
    ks = np.unique(np.linspace(10, len(fs), 200).astype(int))
    uniform = float(min(cm[k - 1] * np.exp(-effort / k) + 1 - cm[k - 1] for k in ks))
    two = uniform
    coarse = ks[::3]
    for i, k2 in enumerate(coarse):  # a loop over the outer level set
        for k1 in coarse[:i]:
            for share in np.linspace(0.05, 0.95, 19):
                e_in, e_out = share * effort / k1, (1 - share) * effort / k2
                two = min(two, float(cm[k1 - 1] * np.exp(-e_out - e_in) + (cm[k2 - 1] - cm[k1 - 1]) * np.exp(-e_out)
                                     + 1 - cm[k2 - 1]))
    lf = np.log(fs)
    level = brentq(lambda lam: float(np.maximum(lf - lam, 0).sum()) - effort, float(lf.min()) - 60.0, float(lf.max()))
    koopman = float((fs * np.exp(-np.maximum(lf - level, 0))).sum())
    return uniform, two, koopman


def row(size: int) -> dict[str, Any]:
    t0 = time.perf_counter()
    mission = parse_mission(team_of(json.loads(MISSION.read_text()), size, 60.0))
    members = mission.members()
    v_max, tf = members[0].limits.v_max_m_s, mission.nominal_duration_s
    starts = [build_context(m).start for m in members]
    fine = resolved_mission(mission, resolution(mission, per_range=8))
    every = split_lawnmowers(mission)
    split = resolved_miss(mission, [Polyline(p, v_max) for p in every.paths_m], resolved=fine)
    ctx = build_context(resolved_mission(mission, resolution(mission, per_range=4)).members()[0])
    f = ctx.target_prior().ravel()
    f = f / f.sum()
    cells, cell_m = ctx.grid.cells_xy, ctx.grid.dx_m
    level = min(resolved_miss(mission, [Polyline(p, v_max) for p in level_set_team(mission, starts, cells, f, cell_m, q, k, a)],
                              resolved=fine)
                for q, k, a in itertools.product(LEVELS, LANE_FACTORS, (0, 1)))
    interp = RegularGridInterpolator((ctx.grid.ys, ctx.grid.xs), ctx.target_prior(), bounds_error=False, fill_value=0.0)
    slow = split
    layouts = list(dict.fromkeys((lay.mass_fraction, lay.split, lay.track_deg, lay.spacing_factor)
                                 for lay in every.ranked))[:SLOW_LAYOUTS]
    for _fraction, sp, track, factor in layouts:  # a loop over the best split layouts
        paths = []
        for v, m in enumerate(members):
            lanes = iamsar.parallel_track(iamsar.box_region(*sp.strip_of(v)), spacing_m=factor * half_width_m(m),
                                          track_deg=track, start=starts[v]).reshape(-1, 2)
            paths.append(np.concatenate([starts[v][None], lanes, lanes[::-1], lanes]))  # room to repeat
        for beta, q in SLOW_PROFILES:
            f_q = float(np.quantile(f[f > 0], q))

            def speed(x: np.ndarray, beta: float = beta, f_q: float = f_q) -> np.ndarray:
                return v_max * np.clip((np.maximum(interp(x[:, ::-1]), 1e-300) / f_q) ** -beta, SLOW_MIN, 1.0)
            slow = min(slow, resolved_miss(mission, [VariableSpeed(p, speed) for p in paths], resolved=fine))
    offsets = np.arange(-members[0].sensor.range_max_m, members[0].sensor.range_max_m + 0.25, 0.5)
    per_metre = float(graded.lateral_exposure(ctx.sensor, v_max, offsets).sum() * 0.5)
    uniform, two, koopman = lossless(f, per_metre * size * v_max * tf / cell_m**2)
    reach = reach_bound(fine).j_lower
    return {"vehicles": size, "split_res": split, "level_set": level, "slower": slow, "uniform": uniform,
            "two_level": two, "koopman": koopman, "reach": reach, "seconds": time.perf_counter() - t0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="1,2,3,4", help="team sizes (comma-separated)")
    args = ap.parse_args()
    cols = ("level_set", "slower", "uniform", "two_level", "koopman", "reach")
    print(f"{'V':>2} {'split res':>9} " + " ".join(f"{c.replace('_', '-'):>9}" for c in cols)
          + "  (each J / split res)  seconds")
    for size in (int(s) for s in args.sizes.split(",")):
        r = row(size)
        print(f"{size:>2} {r['split_res']:9.4f} " + " ".join(f"{r[c] / r['split_res']:9.3f}" for c in cols)
              + f"  {r['seconds']:21.0f}", flush=True)


if __name__ == "__main__":
    main()
