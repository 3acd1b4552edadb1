"""`gcs simulate --closed-loop`: the `compare` object of RESULT.json (closed loop, open loop, search pattern)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import click


def load_replan_settings(path: Path | None, *, plan_accel_m_s2: float | None, mission: Any = None) -> Any:
    """Replan settings from a JSON file, over these defaults: no wall-clock budget (so runs repeat);
    as ``gcs fly --adaptive``, no more acceleration than the plan's certified bound; and, given the
    mission, a replan every window segment (``period_s`` at least 4 s, one segment of the window
    replan: 15 s on a 10-minute wide-area flight, so a run is 40 replans, not 150)."""
    from planner import ReplanError, ReplanSettings, build_context, replan_segment_s

    try:
        data = {} if path is None else json.loads(path.read_text())
        if not isinstance(data, dict):
            raise ReplanError(f"expected a JSON object of settings, got {type(data).__name__}")
        data.setdefault("time_budget_s", 0.0)
        data.setdefault("accel_max_m_s2", plan_accel_m_s2)
        settings = ReplanSettings.from_dict(data)
        if mission is not None and "period_s" not in data and settings.window_segments is not None:
            segment = replan_segment_s(build_context(mission), settings)
            settings = ReplanSettings.from_dict({**data, "period_s": max(settings.period_s, round(segment, 3))})
        return settings
    except (OSError, json.JSONDecodeError, ReplanError, TypeError) as exc:
        click.echo(f"gcs simulate: rejected replan settings {path}: {exc}", err=True)
        sys.exit(2)


def compare_block(
    mission: Any, plan: Any, *, runs: int, seed: int, target_xy: tuple[float, float] | None, settings: Any,
    p_detect: float | None, p_false: float | None, sim_p_detect: float | None, sim_p_false: float | None,
    workers: int,
) -> dict:
    """Fly the runs under the three policies (common random numbers) and summarise each."""
    from tqdm import tqdm

    from planner import (
        POLICIES,
        CompareSetup,
        compare_policies,
        expected_shares,
        paired_margin,
        summarise,
        with_survey,
    )

    setup = with_survey(CompareSetup(
        mission=mission, plan_pieces=tuple(plan.pieces()),
        settings=settings, target_xy_m=target_xy, p_detect=p_detect, p_false=p_false,
        sim_p_detect=sim_p_detect, sim_p_false=sim_p_false, seed=seed,
    ))
    bar = tqdm(total=runs, desc="closed loop", unit="run", disable=not sys.stderr.isatty(), file=sys.stderr)

    def progress(done: int) -> None:
        bar.n = done
        bar.refresh()

    try:
        outcomes = compare_policies(setup, runs=runs, workers=workers, progress=progress)
    finally:
        bar.close()
    t_f = mission.nominal_duration_s
    block: dict[str, Any] = {p: summarise(outcomes[p], duration_s=t_f) for p in POLICIES}
    for policy, share in expected_shares(setup).items():
        block[policy]["detected_share_expected"] = share
    block["margins"] = {
        "closed_minus_open": paired_margin(outcomes["closed_loop"], outcomes["open_loop"]),
        "open_minus_pattern": paired_margin(outcomes["open_loop"], outcomes["pattern"]),
    }
    block["pattern"]["survey"] = setup.survey_label
    block["replan_settings"] = dict(settings.__dict__)
    block["notes"] = ("same runs, targets and measurement draws for every policy; time_to_detection over the "
                      "runs that detected the target; ci95: Wilson interval (shares), normal interval of the "
                      "paired difference (margins); detected_share_expected: the exact "
                      "probability of a detection by t_f of a fixed path (no sampling noise)")
    return block
