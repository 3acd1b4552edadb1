"""A team flight's state read from its rows: the start gate lives in a thread of the service, so once
no member is active (a service restart interrupts them all) the team flight no longer says it waits."""

from __future__ import annotations

from typing import Any

from service_helpers import AUTH, small_mission

from gcs.api.teams import GATE_ENDED
from gcs.db.models import Flight, TeamFlight

API = "/api/v1"


def test_a_gate_whose_members_were_all_interrupted_is_not_flying(client: Any) -> None:
    mid = client.post(f"{API}/missions", json=small_mission()).json()["id"]
    vid = client.post(f"{API}/vehicles", headers=AUTH, json={"url": "udpout:127.0.0.1:9"}).json()["id"]
    services = client.app.state.services
    with services.sessions.begin() as session:
        row = TeamFlight(mission_id=mid, plan_id=1, members={"alpha": vid}, policy="hold", time_scale=1.0,
                         message="1 vehicles: alpha on vehicle 1; start gate: members depart one at a time (alpha)")
        session.add(row)
        session.flush()
        tid = row.id
        flight = Flight(mission_id=mid, plan_id=1, vehicle_id=vid, status="running", message="", progress=0.0,
                        time_scale=1.0, team_flight_id=tid, team_member="alpha")
        session.add(flight)
    waiting = client.get(f"{API}/team-flights/{tid}").json()
    assert waiting["status"] == "flying" and waiting["start_gate"].startswith("members depart"), waiting
    with services.sessions.begin() as session:  # what the startup sweep leaves of a flight a restart cut
        session.get(Flight, flight.id).status = "interrupted"
    after = client.get(f"{API}/team-flights/{tid}").json()
    assert after["status"] == "failed", after
    assert after["start_gate"].startswith(GATE_ENDED) and "members depart" in after["start_gate"], after
