"""Search campaigns through the API (``POST /campaigns``), the CLI (``gcs campaign``), on local
processes and on a real Dask LocalCluster: the same result, bit for bit, as one core."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from typing import Any

import pytest
from click.testing import CliRunner
from cluster_support import cluster_client, local_cluster
from fastapi.testclient import TestClient
from service_helpers import AUTH, small_mission

from gcs.api.main import create_app
from gcs.cli import main as cli
from gcs.settings import Settings
from planner import parse_campaign, run_campaign

API = "/api/v1"


def spec(runs: int = 40) -> dict[str, Any]:
    return {"name": "two ways", "missions": [small_mission()], "seeds": [0, 1], "runs": runs, "batch_runs": 10,
            "planners": [{"label": "optimised", "planner": {}},
                         {"label": "auto pattern", "planner": {"pattern": {"kind": "auto"}}}]}


@pytest.fixture(scope="module")
def one_core() -> dict[str, Any]:
    """The campaign run in this process, task after task: the reference."""
    return run_campaign(parse_campaign(spec()))


def wait_campaign(client: TestClient, cid: int, timeout_s: float = 120.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        row = client.get(f"{API}/campaigns/{cid}").json()
        if row["status"] not in ("queued", "running"):
            return row
        assert time.monotonic() < deadline, f"campaign {cid} still {row['status']} after {timeout_s} s: {row}"
        time.sleep(0.1)


def test_the_table_is_what_the_counts_say(one_core: dict[str, Any]) -> None:
    rows = {r["planner"]: r for r in one_core["rows"]}
    assert set(rows) == {"optimised", "auto pattern"}
    for r in rows.values():
        assert r["runs"] == 80 and [s["runs"] for s in r["by_seed"]] == [40, 40]
        assert r["detected"] == sum(s["detected"] for s in r["by_seed"])
        assert r["detected_share"] == r["detected"] / 80
        low, high = r["detected_share_ci95"]
        assert low <= r["detected_share"] <= high
        assert r["detection_share_by_time"][-1] == r["detected_share"]
        if r["detected"] > 1:
            t_low, t_high = r["time_to_detection_ci95_s"]
            assert t_low < r["time_to_detection_mean_s"] < t_high
    # the simulated share agrees with the plan's own 1 - J within the interval's reach
    for r in rows.values():
        assert abs(r["detected_share"] - (1 - r["plan_objective"])) < 0.2


def test_a_bad_campaign_is_refused_naming_the_field(client: TestClient) -> None:
    for body, field in (({**spec(), "runs": 0}, "runs"), ({**spec(), "seeds": [1, 1]}, "seeds"),
                        ({**spec(), "colour": "red"}, "colour"), ({**spec(), "missions": [{"name": "x"}]}, "missions[0]")):
        r = client.post(f"{API}/campaigns", json=body)
        assert r.status_code == 422, r.text
        assert field in r.json()["detail"] if "detail" in r.json() else field in r.text
    assert client.get(f"{API}/campaigns").json()["total"] == 0  # nothing stored
    assert client.post(f"{API}/campaigns", json=spec(), headers={"Authorization": "Bearer wrong"}).status_code == 401


@pytest.mark.slow  # spawns two planning processes: 10-20 s on a shared 2-core machine
def test_a_campaign_on_local_processes_equals_one_core(settings: Settings, one_core: dict[str, Any]) -> None:
    with TestClient(create_app(settings.model_copy(update={"campaign_workers": 2})), headers=AUTH) as client:
        r = client.post(f"{API}/campaigns", json=spec())
        assert r.status_code == 202, r.text
        row = wait_campaign(client, r.json()["id"])
        assert row["status"] == "succeeded", row
        assert row["progress"] == 1.0 and "2 local processes" in row["message"]
        assert row["result"]["rows"] == one_core["rows"]
        png = client.get(row["plot"])
        assert png.status_code == 200 and png.content.startswith(b"\x89PNG")


@pytest.fixture(scope="module")
def cluster() -> Iterator[Any]:
    with local_cluster(2) as c:
        yield c


def test_a_campaign_on_the_dask_cluster_equals_one_core(settings: Settings, cluster: Any,
                                                       one_core: dict[str, Any]) -> None:
    cfg = settings.model_copy(update={"dask_scheduler": cluster.scheduler_address})
    with TestClient(create_app(cfg), headers=AUTH) as client:
        cid = client.post(f"{API}/campaigns", json=spec()).json()["id"]
        seen = set()
        while (row := client.get(f"{API}/campaigns/{cid}").json())["status"] in ("queued", "running"):
            seen.add(row["stage"])
            time.sleep(0.05)
        assert row["status"] == "succeeded", row
        assert "Dask cluster" in row["message"]
        assert row["result"]["rows"] == one_core["rows"]
        assert seen & {"planning", "simulating"}  # progress was visible on the way


@pytest.mark.slow
def test_a_worker_killed_mid_campaign_changes_nothing(settings: Settings, cluster: Any,
                                                     one_core: dict[str, Any]) -> None:
    """A worker SIGKILLed while the plans are made: its task runs again on the other worker
    (its seed is the campaign's), and the result is still the one-core one."""
    import os
    import signal

    cfg = settings.model_copy(update={"dask_scheduler": cluster.scheduler_address})
    with TestClient(create_app(cfg), headers=AUTH) as client, cluster_client(cluster) as dask:
        cid = client.post(f"{API}/campaigns", json=spec()).json()["id"]
        deadline = time.monotonic() + 30
        while client.get(f"{API}/campaigns/{cid}").json()["stage"] != "planning":
            assert time.monotonic() < deadline, "the campaign did not start planning"
            time.sleep(0.02)
        # the stage turns "planning" before the plan tasks reach a worker: wait until one holds one
        while not (busy := [w for w, keys in dask.processing().items() if keys]):
            stage = client.get(f"{API}/campaigns/{cid}").json()["stage"]
            assert stage == "planning" and time.monotonic() < deadline, f"no worker ran a plan task (stage {stage})"
            time.sleep(0.01)
        os.kill(dask.run(os.getpid, workers=busy[:1])[busy[0]], signal.SIGKILL)
        row = wait_campaign(client, cid)
        assert row["status"] == "succeeded", row
        assert row["result"]["rows"] == one_core["rows"]


def test_gcs_campaign_on_the_cluster_and_on_one_core(tmp_path, cluster: Any, one_core: dict[str, Any]) -> None:
    path = tmp_path / "campaign.json"
    path.write_text(json.dumps(spec()))
    runner = CliRunner()
    out = tmp_path / "result.json"
    r = runner.invoke(cli, ["campaign", str(path), "-o", str(out), "--png", str(tmp_path / "c.png"),
                            "--scheduler", cluster.scheduler_address])
    assert r.exit_code == 0, r.output
    assert "auto pattern" in r.output and "Dask cluster" in r.output
    assert json.loads(out.read_text())["rows"] == one_core["rows"]
    assert (tmp_path / "c.png").read_bytes().startswith(b"\x89PNG")
    path.write_text(json.dumps({**spec(), "batch_runs": -1}))
    bad = runner.invoke(cli, ["campaign", str(path)])
    assert bad.exit_code == 2 and "batch_runs" in bad.output
