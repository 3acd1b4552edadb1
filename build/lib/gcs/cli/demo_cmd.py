"""``gcs demo``: the whole system on one machine, in one command.

Starts the service (uvicorn on an ephemeral 127.0.0.1 port, a temporary SQLite
file unless ``--db`` names one), a fake autopilot (PX4 by default) with its
simulated camera and a hidden target (seeded), then drives the scenario-2 mission
through the REST API: plan, fly, scans, map. Pictures go to ``--out``.
"""

from __future__ import annotations

import json
import secrets
import sys
import tempfile
from importlib import resources
from pathlib import Path
from typing import Any

import click


def scenario_mission(name: str = "detection-2-beta") -> dict[str, Any]:
    """A mission file shipped as package data in ``gcs/scenarios/``."""
    text = resources.files("gcs").joinpath("scenarios", f"{name}.json").read_text()
    return json.loads(text)


@click.command("demo")
@click.option("--out", "out_dir", default="demo-output", show_default=True,
              type=click.Path(file_okay=False, path_type=Path), help="Folder for the pictures and logs.")
@click.option("--db", "db_url", default=None, help="SQLAlchemy URL [default: a temporary SQLite file].")
@click.option("--flavor", type=click.Choice(["px4", "ardupilot"]), default="px4", show_default=True)
@click.option("--time-scale", default=5.0, show_default=True, type=click.FloatRange(0.5, 20.0),
              help="Simulated seconds per wall second, for the fake and the setpoint stream.")
@click.option("--seed", default=0, show_default=True, type=int, help="Seeds the target, camera and fake.")
@click.option("--target-anywhere", is_flag=True,
              help="Draw the hidden target from the whole prior, not only from the cells the plan "
         "detects a target in with probability >= 0.8.")
def demo(out_dir: Path, db_url: str | None, flavor: str, time_scale: float, seed: int,
         target_anywhere: bool) -> None:
    """Plan, fly and search detection scenario 2 on a fake autopilot, through the REST API."""
    import numpy as np

    from gcs.api.server import ServiceProcess
    from gcs.demo_flow import DemoError, run_demo
    from sitl_fixtures import CameraSpec, FakeAutopilot, SimulatedCamera

    mission = scenario_mission()
    token = secrets.token_hex(16)
    with tempfile.TemporaryDirectory(prefix="gcs-demo-") as tmp:
        db = db_url or f"sqlite:///{Path(tmp) / 'demo.db'}"
        service = ServiceProcess(db_url=db, token=token, data_dir=out_dir / "logs",
                                 log_path=out_dir / "logs" / "service.log")
        sensor = mission["sensor"]
        spec = CameraSpec(fov_deg=sensor["fov_deg"], range_min_m=sensor["range_min_m"],
                          range_max_m=sensor["range_max_m"], shape_alpha=sensor["shape_alpha"],
                          false_alarm_ratio=sensor["false_alarm_ratio"])
        circles = [(*o["center_m"], o["radius_m"]) for o in mission["obstacles"] if o["kind"] == "circle"]
        polygons = [o["vertices_m"] for o in mission["obstacles"] if o["kind"] == "polygon"]

        def camera(target: Any) -> SimulatedCamera:
            return SimulatedCamera(spec, target, np.random.default_rng(seed + 1), circles=circles,
                                   polygons=polygons)

        click.echo(f"[demo] service starting (database {db}, log {service.log_path})")
        try:
            with service as server, FakeAutopilot(
                flavor=flavor, listen="udpin:127.0.0.1:0", time_scale=time_scale, seed=seed,
                ready_after_s=2.0,  # a short settle: the real autopilots take 35-44 s
            ) as fake:
                host, port = fake.address
                click.echo(f"[demo] service at {server.url} (OpenAPI at {server.url}/docs); "
                           f"fake {flavor} autopilot at udp {host}:{port}")
                result = run_demo(
                    server.url, token=token, mission=mission, vehicle_url=f"udpout:{host}:{port}",
                    fake=fake, camera_factory=camera, seed=seed, time_scale=time_scale,
                    out_dir=out_dir, min_detection=0.0 if target_anywhere else 0.8, echo=click.echo,
                )
        except DemoError as exc:
            click.echo(f"[demo] failed: {exc}", err=True)
            sys.exit(1)
    ok = result.flight["status"] == "succeeded"
    verdict = "found" if result.found else "NOT found"
    click.echo(f"[demo] target {verdict} (peak {result.peak_distance_cells:.0f} cell(s) from it); "
               f"pictures in {out_dir}/")
    if not ok:
        click.echo(f"[demo] the flight did not complete: {result.flight['message']}", err=True)
        sys.exit(1)
