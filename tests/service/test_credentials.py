"""Scoped credentials and the audit trail: every write route declares a scope (401 without a
credential, 403 with another scope, neither with its own), tokens are stored as hashes only,
revoked credentials are refused, bad credentials are a clear 4xx with nothing stored, and each
of these requests leaves an audit row."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path
from typing import Any

import pytest
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient
from service_helpers import AUTH, small_mission

from gcs.api.auth import MAX_TOKEN_CHARS, SCOPES
from gcs.api.main import create_app
from gcs.settings import Settings

API = "/api/v1"
WRITES = {"POST", "PUT", "PATCH", "DELETE"}
FALSE_SCAN = {"time_s": 5.0, "vehicle": {"position_m": [100.0, 100.0], "heading_deg": 0.0},
              "detections": [[120.0, 110.0]]}


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def make(client: Any, *scopes: str, name: str = "c", mission_id: int | None = None,
         headers: dict[str, str] = AUTH) -> dict[str, Any]:
    body: dict[str, Any] = {"name": name, "scopes": list(scopes)}
    if mission_id is not None:
        body["mission_id"] = mission_id
    response = client.post(f"{API}/credentials", json=body, headers=headers)
    assert response.status_code == 201, response.text
    return response.json()


def anonymous(client: Any) -> None:
    """Drop the fixture's default operator token: requests carry only what they are given."""
    client.headers.pop("Authorization", None)


def declared_scope(route: APIRoute) -> str | None:
    names = [d.call.__name__ for d in route.dependant.dependencies if d.call is not None]
    scopes = [n.removeprefix("require_") for n in names if n.startswith("require_")]
    return scopes[0] if len(scopes) == 1 else None


def flat_routes(routes: list[Any]) -> list[Any]:
    """``app.routes`` with included routers opened (FastAPI keeps them as one entry each)."""
    out: list[Any] = []
    for route in routes:
        if hasattr(route, "effective_candidates"):
            out.extend(flat_routes(route.effective_candidates()))
        else:
            out.append(route)
    return out


def write_routes(app: Any) -> list[tuple[str, str, APIRoute]]:
    """(method, path with its prefix, the APIRoute) of every write route of the app."""
    found = []
    for route in flat_routes(app.routes):
        api_route = getattr(route, "original_route", route)
        if isinstance(api_route, APIRoute):
            found += [(method, route.path, api_route) for method in (route.methods or set()) & WRITES]
    return sorted(found, key=lambda t: t[:2])


def test_every_write_route_declares_one_scope_and_enforces_it(client: Any) -> None:
    """Enumerates app.routes: a new write route without a scope dependency fails here."""
    victim = make(client, "read", name="revoked by DELETE /credentials/1")  # id 1
    tokens = {scope: make(client, scope, name=scope)["token"] for scope in SCOPES}
    anonymous(client)
    routes = write_routes(client.app)
    assert len(routes) >= 16, [p for _, p, _ in routes]
    for method, template, route in routes:
        scope = declared_scope(route)
        assert scope in SCOPES, f"{method} {template} declares no scope (one of {SCOPES})"
        path = re.sub(r"\{[^}]+\}", "1", template)
        response = client.request(method, path, json={})
        assert response.status_code == 401, (method, template, response.text)
        assert f"scope '{scope}'" in response.json()["detail"]
        wrong = next(s for s in SCOPES if s != scope and s != "admin")
        response = client.request(method, path, json={}, headers=bearer(tokens[wrong]))
        assert response.status_code == 403, (method, template, response.text)
        assert f"scope '{scope}'" in response.json()["detail"]
        response = client.request(method, path, json={}, headers=bearer(tokens[scope]))
        assert response.status_code not in (401, 403), (method, template, response.text)
    assert client.get(f"{API}/missions").json()["total"] == 0
    listed = client.get(f"{API}/credentials", headers=AUTH).json()["items"]
    assert listed[0]["id"] == victim["id"] and listed[0]["revoked_at"] is not None
    audit = client.get(f"{API}/audit", headers=AUTH, params={"limit": 1000}).json()
    by_status = [row["status"] for row in audit["items"]]
    assert by_status.count(401) == len(routes) and by_status.count(403) == len(routes)
    audited = {(row["method"], row["route"]) for row in audit["items"]}
    assert {(m, p) for m, p, _ in routes} <= audited


def test_false_detection_scan_is_refused_without_a_camera_credential(client: Any) -> None:
    mission = client.post(f"{API}/missions", json=small_mission()).json()["id"]
    plan_only = make(client, "plan", "pilot", name="no camera")["token"]
    anonymous(client)
    for headers, code in [({}, 401), (bearer(plan_only), 403), (bearer("gcs_" + "x" * 43), 401)]:
        response = client.post(f"{API}/missions/{mission}/scans", json=FALSE_SCAN, headers=headers)
        assert response.status_code == code, response.text
        assert "scope 'camera'" in response.json()["detail"]
    assert client.get(f"{API}/missions/{mission}/scans").json()["total"] == 0
    camera = make(client, "camera", name="cam")
    assert client.post(f"{API}/missions/{mission}/scans", json=FALSE_SCAN,
                       headers=bearer(camera["token"])).status_code == 201
    rows = client.get(f"{API}/audit", headers=AUTH).json()["items"]
    scans = [(r["status"], r["credential_name"], r["targets"]) for r in rows if r["route"].endswith("/scans")]
    assert scans == [(401, None, {"mission_id": mission}), (403, "no camera", {"mission_id": mission}),
                     (401, None, {"mission_id": mission}), (201, "cam", {"mission_id": mission})]


def test_camera_credential_for_one_mission_cannot_post_to_another(client: Any) -> None:
    first, second = (client.post(f"{API}/missions", json=small_mission()).json()["id"] for _ in range(2))
    camera = make(client, "camera", name="cam of 1", mission_id=first)
    assert camera["mission_id"] == first and "token" in camera
    anonymous(client)
    response = client.post(f"{API}/missions/{second}/scans", json=FALSE_SCAN, headers=bearer(camera["token"]))
    assert response.status_code == 403, response.text
    assert f"mission {first} only" in response.json()["detail"]
    assert client.get(f"{API}/missions/{second}/scans").json()["total"] == 0
    assert client.post(f"{API}/missions/{first}/scans", json=FALSE_SCAN,
                       headers=bearer(camera["token"])).status_code == 201
    rows = client.get(f"{API}/audit", headers=AUTH).json()["items"]
    assert [(r["status"], r["targets"]) for r in rows if r["credential_id"] == camera["id"]] == [
        (403, {"mission_id": second}), (201, {"mission_id": first})]


def test_only_a_hash_is_stored(client: Any, settings: Settings) -> None:
    """Every byte the database holds (the SQLite file and its journal, or every row of every
    table of the PostgreSQL database) has the token's hash and not the token."""
    created = make(client, "pilot", name="pilot")
    token = created["token"]
    assert token.startswith("gcs_") and len(token) >= 40
    assert all("token" not in row and "token_hash" not in row
               for row in client.get(f"{API}/credentials").json()["items"])
    client.app.state.services.engine.dispose()  # checkpoint nothing away: read every file of the database
    if settings.db_url.startswith("sqlite"):
        path = Path(settings.db_url.removeprefix("sqlite:///"))
        stored = b"".join(p.read_bytes() for p in path.parent.glob(path.name + "*"))
    else:  # every row of every table of the service's database, as PostgreSQL's COPY writes it
        import psycopg
        from sqlalchemy.engine import make_url

        url = make_url(settings.db_url)
        stored = b""
        with psycopg.connect(host=url.host, port=url.port, user=url.username, dbname=url.database) as conn:
            tables = [r[0] for r in conn.execute("SELECT tablename FROM pg_tables WHERE schemaname = 'public'")]
            assert "credentials" in tables, tables
            for table in tables:
                with conn.cursor().copy(f'COPY "{table}" TO STDOUT') as copy:
                    stored += b"".join(bytes(block) for block in copy)
    assert token.encode() not in stored and token[4:].encode() not in stored
    assert hashlib.sha256(token.encode()).hexdigest().encode() in stored


def test_revoked_credential_is_refused(client: Any) -> None:
    created = make(client, "plan", name="planner")
    anonymous(client)
    assert client.post(f"{API}/missions", json=small_mission(), headers=bearer(created["token"])).status_code == 201
    revoked = client.delete(f"{API}/credentials/{created['id']}", headers=AUTH)
    assert revoked.status_code == 200 and revoked.json()["revoked_at"] is not None
    response = client.post(f"{API}/missions", json=small_mission(), headers=bearer(created["token"]))
    assert response.status_code == 401 and "revoked" in response.json()["detail"]
    assert client.get(f"{API}/missions").json()["total"] == 1
    assert client.delete(f"{API}/credentials/999", headers=AUTH).status_code == 404
    rows = client.get(f"{API}/audit", headers=AUTH).json()["items"]
    assert [(r["method"], r["status"]) for r in rows][-4:] == [
        ("POST", 201), ("DELETE", 200), ("POST", 401), ("DELETE", 404)]


@pytest.mark.parametrize(
    ("headers", "words"),
    [
        ({"Authorization": "Bearer"}, "malformed"),
        ({"Authorization": "Basic dXNlcjpwYXNz"}, "malformed"),
        ({"Authorization": "Bearer gcs_not-a-credential"}, "unknown or revoked"),
        ({"Authorization": "Bearer " + "gcs_" + "a" * MAX_TOKEN_CHARS}, "too long"),
        ({"Authorization": "Bearer " + "a" * 20_000}, "too long"),
    ],
)
def test_bad_credentials_are_401_and_nothing_is_stored(client: Any, headers: dict[str, str], words: str) -> None:
    anonymous(client)
    response = client.post(f"{API}/missions", json=small_mission(), headers=headers)
    assert response.status_code == 401, response.text
    assert words in response.json()["detail"] and response.headers["www-authenticate"] == "Bearer"
    assert client.get(f"{API}/missions").json()["total"] == 0
    rows = client.get(f"{API}/audit", headers=AUTH).json()["items"]
    assert [(r["route"], r["status"], r["credential_id"]) for r in rows] == [(f"{API}/missions", 401, None)]


@pytest.mark.parametrize(
    ("body", "words"),
    [
        ({"name": "x", "scopes": ["root"]}, "scopes.0"),
        ({"name": "x", "scopes": []}, "scopes"),
        ({"name": "", "scopes": ["read"]}, "name"),
        ({"name": "x", "scopes": ["camera"], "mission_id": 0}, "mission_id"),
        ({"name": "x", "scopes": ["read"], "token": "gcs_mine"}, "token"),
    ],
)
def test_bad_credential_requests_are_422_and_nothing_is_stored(client: Any, body: dict[str, Any],
                                                              words: str) -> None:
    response = client.post(f"{API}/credentials", json=body)
    assert response.status_code == 422, response.text
    assert words in response.json()["detail"]
    assert client.get(f"{API}/credentials").json()["total"] == 0
    assert [r["status"] for r in client.get(f"{API}/audit").json()["items"]] == [422]


def test_reads_need_a_read_credential_when_required(tmp_path: Path) -> None:
    settings = Settings(db_url=f"sqlite:///{tmp_path / 'gcs.db'}", data_dir=tmp_path / "data",
                        api_token="operator-token", plan_executor="thread", read_credential="required")
    with TestClient(create_app(settings)) as client:
        operator = bearer("operator-token")
        reader = make(client, "read", name="console", headers=operator)["token"]
        camera = make(client, "camera", name="cam", headers=operator)["token"]
        response = client.get(f"{API}/missions")
        assert response.status_code == 401 and "scope 'read'" in response.json()["detail"]
        assert client.get("/").status_code == 200  # the console page: it asks for the credential
        response = client.get(f"{API}/missions", headers=bearer(camera))
        assert response.status_code == 403 and "scope 'read'" in response.json()["detail"]
        assert client.get(f"{API}/missions", headers=bearer(reader)).status_code == 200
        assert client.get(f"{API}/missions", headers=operator).status_code == 200
        with client.websocket_connect(f"{API}/stream?access_token={reader}") as socket:
            assert "flights" in socket.receive_json()
        from starlette.websockets import WebSocketDisconnect
        with pytest.raises(WebSocketDisconnect), client.websocket_connect(f"{API}/stream") as socket:
            socket.receive_json()
        response = client.post(f"{API}/missions", json=small_mission(), headers=bearer(reader))
        assert response.status_code == 403 and "scope 'plan'" in response.json()["detail"]


def test_credentials_me_says_what_the_credential_allows(client: Any) -> None:
    camera = make(client, "camera", "read", name="cam", mission_id=4)
    assert client.get(f"{API}/credentials/me").json() == {
        "id": None, "name": "operator (GCS_API_TOKEN)", "scopes": list(SCOPES), "mission_id": None}
    anonymous(client)
    assert client.get(f"{API}/credentials/me", headers=bearer(camera["token"])).json() == {
        "id": camera["id"], "name": "cam", "scopes": ["read", "camera"], "mission_id": 4}
    assert client.get(f"{API}/credentials/me").status_code == 401


def test_reads_are_open_on_loopback_by_default(client: Any, settings: Settings) -> None:
    assert not settings.reads_need_credential
    assert settings.model_copy(update={"host": "0.0.0.0"}).reads_need_credential
    anonymous(client)
    assert client.get(f"{API}/missions").status_code == 200


def test_stored_credential_alone_enables_writes(tmp_path: Path) -> None:
    """No GCS_API_TOKEN: writes refuse (503) until a credential exists, then need it."""
    settings = Settings(db_url=f"sqlite:///{tmp_path / 'gcs.db'}", data_dir=tmp_path / "data",
                        plan_executor="thread")
    with TestClient(create_app(settings)) as client:
        response = client.post(f"{API}/missions", json=small_mission())
        assert response.status_code == 503 and "gcs credentials create" in response.json()["detail"]
        from gcs.api.auth import create_credential
        with client.app.state.services.sessions() as session:
            _, token = create_credential(session, name="planner", scopes=["plan"])
        assert client.post(f"{API}/missions", json=small_mission()).status_code == 401
        assert client.post(f"{API}/missions", json=small_mission(), headers=bearer(token)).status_code == 201


def test_cli_creates_lists_and_revokes_on_the_service_database(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from gcs.cli import main

    db = f"sqlite:///{tmp_path / 'gcs.db'}"
    runner = CliRunner()
    made = runner.invoke(main, ["credentials", "create", "--name", "ops", "--scope", "plan", "--scope", "pilot",
                                "--db", db])
    assert made.exit_code == 0, made.output
    token = made.stdout.strip().splitlines()[-1]
    assert token.startswith("gcs_")
    admin = runner.invoke(main, ["credentials", "create", "--name", "boss", "--scope", "admin", "--db", db])
    admin_token = admin.stdout.strip().splitlines()[-1]
    bad = runner.invoke(main, ["credentials", "create", "--name", "x", "--scope", "root", "--db", db])
    assert bad.exit_code == 2 and "'root' is not one of" in bad.output
    settings = Settings(db_url=db, data_dir=tmp_path / "data", plan_executor="thread")
    with TestClient(create_app(settings)) as client:
        assert client.post(f"{API}/missions", json=small_mission(), headers=bearer(token)).status_code == 201
        listed = runner.invoke(main, ["credentials", "list", "--db", db])
        assert listed.exit_code == 0 and "\tops\tplan,pilot\t" in listed.stdout and token not in listed.stdout
        assert runner.invoke(main, ["credentials", "revoke", "1", "--db", db]).exit_code == 0
        assert client.post(f"{API}/missions", json=small_mission(), headers=bearer(token)).status_code == 401
        missing = runner.invoke(main, ["credentials", "revoke", "7", "--db", db])
        assert missing.exit_code == 1 and "no credential with id 7" in missing.output
        rows = client.get(f"{API}/audit", headers=bearer(admin_token)).json()["items"]
        assert [(r["route"], r["targets"], r["status"]) for r in rows] == [
            ("gcs credentials create", {"credential_id": 1}, 201),
            ("gcs credentials create", {"credential_id": 2}, 201),
            (f"{API}/missions", {"created": f"{API}/missions/1"}, 201),
            ("gcs credentials revoke", {"credential_id": 1}, 200),
            (f"{API}/missions", {}, 401), ("gcs credentials revoke", {"credential_id": 7}, 404)]


@pytest.mark.both_backends
def test_audit_rows_survive_a_kill_9_of_the_service(tmp_path: Path, db_url: str) -> None:
    import httpx
    from service_helpers import TOKEN
    from sqlalchemy import select
    from sqlalchemy.orm import Session

    from gcs.api.server import ServiceProcess
    from gcs.db.engine import make_engine
    from gcs.db.models import AuditEntry

    service = ServiceProcess(db_url=db_url, token=TOKEN, data_dir=tmp_path / "data",
                             log_path=tmp_path / "service.log", plan_executor="thread")
    with service:
        with httpx.Client(base_url=service.url + API, timeout=30) as c:
            planner = c.post("/credentials", headers=AUTH, json={"name": "planner", "scopes": ["plan"]}).json()
            assert c.post("/missions", json=small_mission()).status_code == 401
            mission = c.post("/missions", json=small_mission(), headers=bearer(planner["token"])).json()["id"]
            assert c.post(f"/missions/{mission}/scans", json=FALSE_SCAN,
                          headers=bearer(planner["token"])).status_code == 403
        service.kill()
    engine = make_engine(db_url)
    try:
        with Session(engine) as session:
            rows = session.scalars(select(AuditEntry).order_by(AuditEntry.id)).all()
            assert [(r.route, r.credential_name, r.status, r.targets) for r in rows] == [
                (f"{API}/credentials", "operator (GCS_API_TOKEN)", 201, {}),
                (f"{API}/missions", None, 401, {}),
                (f"{API}/missions", "planner", 201, {"created": f"{API}/missions/{mission}"}),
                (f"{API}/missions/{{mission_id}}/scans", "planner", 403, {"mission_id": mission}),
            ]
    finally:
        engine.dispose()
