"""The demonstration flow of ``gcs demo``, as a client of the REST API (httpx only).

Every step is a call a client would make: create the mission, plan it as a job,
register the vehicle, fly, feed the camera's detections back as scans, read the
map. The camera rides on the (fake) vehicle: each frame it observes from the
vehicle's true pose and the detections are posted with that pose, as a
perception pipeline tags its frames.

The hidden target is drawn (seeded) from the mission's prior. By default the
draw is restricted to cells the plan searches well (the plan's own probability
of detecting a target there, ``1 - exp(-dt sum_k r)``, docs/maths.md#objective, at
least ``min_detection``, 0.8 by default): the demonstration shows the map converging on a target
the plan can see. ``min_detection=0`` draws from the whole prior.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from planner import PlanFile, build_context, exposure_by_time, parse_mission

API = "/api/v1"
Echo = Callable[[str], None]


class DemoError(RuntimeError):
    """A step of the demonstration failed; the message says which and why."""


@dataclass
class DemoResult:
    mission_id: int
    plan: dict[str, Any]
    flight: dict[str, Any]
    map: dict[str, Any]
    target_m: tuple[float, float]
    peak_m: tuple[float, float]
    peak_distance_cells: float
    scans: int
    detections: int
    pictures: dict[str, Path] = field(default_factory=dict)

    @property
    def found(self) -> bool:
        """The peak is on the target's cell or a neighbour (Chebyshev distance <= 1 cell)."""
        return self.peak_distance_cells <= 1.0


def grid_nodes(mission: dict[str, Any]) -> tuple[np.ndarray, float]:
    """Grid node positions ``(n * n, 2)`` (flat order, docs/maths.md#grid-and-priors) and the spacing dx."""
    a = mission["area"]
    n = int(mission.get("planner", {}).get("grid_points", 41))
    xs = np.linspace(a["x_min_m"], a["x_max_m"], n)
    ys = np.linspace(a["y_min_m"], a["y_max_m"], n)
    gx, gy = np.meshgrid(xs, ys)
    return np.column_stack([gx.ravel(), gy.ravel()]), float(xs[1] - xs[0])


def plan_detection(mission: dict[str, Any], plan: dict[str, Any], cells: np.ndarray) -> np.ndarray:
    """The plan's probability ``(c,)`` of detecting a target at each cell by t_f (eq. 4.17), line of sight included."""
    m = parse_mission(mission)
    ctx = build_context(m)
    traj = PlanFile.model_validate(plan).trajectory()
    t = np.linspace(0.0, traj.duration_s, m.planner.time_samples)
    exposure = exposure_by_time(traj, t, sensor=ctx.sensor, obstacles=ctx.obstacles, cells_xy=cells,
                                start_psi_rad=m.start_psi_rad)
    return 1.0 - np.exp(-exposure[-1])


def draw_target(prior: np.ndarray, cells: np.ndarray, *, rng: np.random.Generator,
                searched: np.ndarray | None, min_detection: float) -> np.ndarray:
    """A cell centre drawn from ``prior`` (restricted to ``searched >= min_detection``)."""
    weights = np.asarray(prior, dtype=float).copy()
    if searched is not None and min_detection > 0:
        weights = np.where(searched >= min_detection, weights, 0.0)
        if not np.any(weights > 0):
            raise DemoError(f"no cell with prior mass is searched with probability >= {min_detection}")
    j = int(rng.choice(weights.size, p=weights / np.sum(weights)))
    return cells[j]


class _Api:
    def __init__(self, client: httpx.Client) -> None:
        self.client = client

    def call(self, method: str, path: str, *, expect: int | tuple[int, ...] = 200, **kwargs: Any) -> Any:
        response = self.client.request(method, API + path, **kwargs)
        codes = (expect,) if isinstance(expect, int) else expect
        if response.status_code not in codes:
            raise DemoError(f"{method} {path}: HTTP {response.status_code}: {response.text[:500]}")
        return response


def run_demo(
    base_url: str,
    *,
    token: str,
    mission: dict[str, Any],
    vehicle_url: str,
    fake: Any,
    camera_factory: Callable[[np.ndarray], Any],
    seed: int,
    time_scale: float,
    out_dir: Path,
    frame_period_s: float = 0.5,
    min_detection: float = 0.8,
    echo: Echo = print,
) -> DemoResult:
    """Plan, fly and search ``mission`` through the API at ``base_url``.

    ``fake`` exposes ``state`` (the vehicle truth: NED metres, yaw radians clockwise
    from north, sim ``time_s``): the camera rides on the vehicle, so it sees from the
    true pose; ``camera_factory(target_xy)`` builds the camera with the hidden target.
    Frames every ``frame_period_s`` mission (simulated) seconds.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    headers = {"Authorization": f"Bearer {token}"}
    with httpx.Client(base_url=base_url, timeout=30.0, headers=headers) as client:
        api = _Api(client)
        created = api.call("POST", "/missions", json=mission, expect=201).json()
        mid = created["id"]
        echo(f"[mission] {created['name']} stored as mission {mid}")
        plan = _plan(api, mid, echo)
        (out_dir / "plan.png").write_bytes(api.call("GET", f"/missions/{mid}/plan/picture.png").content)
        echo(f"[plan] picture: {out_dir / 'plan.png'}")

        cells, dx = grid_nodes(mission)
        prior = np.asarray(api.call("GET", f"/missions/{mid}/map").json()["values"])
        searched = plan_detection(mission, plan, cells)
        target = draw_target(prior, cells, rng=rng, searched=searched, min_detection=min_detection)
        camera = camera_factory(target)
        echo(f"[target] hidden at ({target[0]:.0f}, {target[1]:.0f}) m "
             f"(the plan detects a target there with probability {searched[_nearest(cells, target)]:.2f})")

        vehicle = api.call("POST", "/vehicles", json={"url": vehicle_url, "name": "demo-quad"},
                           expect=201).json()
        vid = vehicle["id"]
        _wait(lambda: api.call("GET", f"/vehicles/{vid}").json()["connected"], 15.0,
              f"vehicle {vid} heartbeat")
        state = api.call("GET", f"/vehicles/{vid}/state").json()
        echo(f"[vehicle] {vid}: {state['flavor']} in {state['mode']} at {vehicle_url}")

        limits = api.call("GET", f"/vehicles/{vid}/limits").json()
        echo(f"[vehicle] limits: {limits['vehicle']} (mission vehicle block)")
        # The M100 mission plans up to 17 m/s, faster than a stock PX4 / ArduCopter allows: the
        # service raises the vehicle's limits for the flight and restores them afterwards.
        flight = api.call("POST", "/flights", json={"mission_id": mid, "vehicle_id": vid,
                                                     "time_scale": time_scale, "set_vehicle_limits": True},
                          expect=201).json()
        fid = flight["id"]
        echo(f"[flight] {fid} started at time scale {time_scale:g}: {flight['message']}")
        scans, detections, flight = _fly_and_scan(api, fid, fake, camera, cells, frame_period_s,
                                                  time_scale, echo)
        tracking = (flight.get("report") or {}).get("tracking") or {}
        echo(f"[flight] {flight['status']}: {flight['message']}")
        if tracking:
            echo(f"[flight] tracking error median {tracking['median_m']:.2f} m, "
                 f"p95 {tracking['p95_m']:.2f} m, max {tracking['max_m']:.2f} m")

        final = api.call("GET", f"/missions/{mid}/map").json()
        (out_dir / "map.png").write_bytes(api.call("GET", f"/missions/{mid}/map/picture.png").content)
        peak = tuple(final["peak"]["position_m"])
        dist = max(abs(peak[0] - target[0]), abs(peak[1] - target[1])) / dx
        echo(f"[map] {scans} scans, {detections} detections; peak at ({peak[0]:.0f}, {peak[1]:.0f}) m "
             f"p = {final['peak']['probability']:.3f}; hidden target at ({target[0]:.0f}, {target[1]:.0f}) m: "
             f"{dist:.0f} cell(s) away")
        echo(f"[map] picture: {out_dir / 'map.png'}")
        return DemoResult(mission_id=mid, plan=plan, flight=flight, map=final,
                          target_m=(float(target[0]), float(target[1])), peak_m=peak,
                          peak_distance_cells=dist, scans=scans, detections=detections,
                          pictures={"plan": out_dir / "plan.png", "map": out_dir / "map.png"})


def _plan(api: _Api, mid: int, echo: Echo) -> dict[str, Any]:
    job = api.call("POST", f"/missions/{mid}/plan", expect=202).json()
    echo(f"[plan] job {job['id']} queued")
    last = -1.0
    while job["status"] in ("queued", "running"):
        time.sleep(0.2)
        job = api.call("GET", f"/jobs/{job['id']}").json()
        if job["progress"] >= last + 0.25:
            last = job["progress"]
            echo(f"[plan] {job['status']} {100 * job['progress']:.0f}% {job['message']}")
    if job["status"] != "succeeded":
        raise DemoError(f"plan job {job['id']} {job['status']}: {job['message']}")
    plan = api.call("GET", f"/missions/{mid}/plan").json()
    c = plan["certificate"]
    echo(f"[plan] J = {plan['objective']:.4f} (probability of not detecting the target), degree "
         f"{plan['degree']}, {plan['duration_s']:.1f} s; certificate ({c['method']}): speed "
         f"{c['speed_min_m_s']:.2f}..{c['speed_max_m_s']:.2f} m/s, turn rate <= "
         f"{c.get('turn_rate_max_deg_s') or 0:.1f} deg/s, clearance >= {c.get('clearance_min_m') or 0:.2f} m, "
         f"feasible {plan['feasible']}")
    return plan


def _fly_and_scan(api: _Api, fid: int, fake: Any, camera: Any, cells: np.ndarray, frame_period_s: float,
                  time_scale: float, echo: Echo) -> tuple[int, int, dict[str, Any]]:
    scans = detections = 0
    t_start: float | None = None
    next_frame = 0.0
    last_echo = -10.0
    flight = api.call("GET", f"/flights/{fid}").json()
    while flight["status"] in ("starting", "running", "holding"):
        if flight["status"] == "running":
            truth = fake.state
            if t_start is None:
                t_start = truth.time_s
            t = truth.time_s - t_start
            if t >= next_frame:
                pos = (float(truth.position_ned_m[1]), float(truth.position_ned_m[0]))
                psi = math.pi / 2.0 - truth.yaw_rad
                frame = camera.observe(pos, psi, cells, time_s=t)
                api.call("POST", f"/missions/{flight['mission_id']}/scans", expect=201, json={
                    "time_s": t, "vehicle": {"position_m": pos, "heading_deg": math.degrees(truth.yaw_rad) % 360},
                    "detections": frame.detections.tolist()})
                scans += 1
                detections += len(frame.detections)
                next_frame = scans * frame_period_s  # a fixed schedule: frame k at k * period
            if t - last_echo >= 5.0:
                last_echo = t
                echo(f"[flight] t = {t:4.1f} s, {100 * flight['progress']:3.0f}% of the plan, "
                     f"{scans} scans, {detections} detections")
        time.sleep(min(0.05, frame_period_s / time_scale / 4))
        flight = api.call("GET", f"/flights/{fid}").json()
    return scans, detections, flight


def _nearest(cells: np.ndarray, xy: np.ndarray) -> int:
    return int(np.argmin(np.sum((cells - xy) ** 2, axis=1)))


def _wait(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise DemoError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(0.1)
