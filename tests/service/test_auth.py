"""Vehicle-commanding endpoints need the API token; without one configured they refuse.
Connection URLs are validated (scheme, port, loopback hosts only by default)."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from service_helpers import AUTH

from gcs.api.main import create_app
from gcs.settings import Settings

API = "/api/v1"

COMMANDS = [
    ("POST", "/vehicles", {"url": "udpout:127.0.0.1:14550"}),
    ("POST", "/flights", {"mission_id": 1, "vehicle_id": 1}),
    ("POST", "/flights/1/hold", None),
    ("POST", "/flights/1/abort", None),
    ("POST", "/missions/1/replan", {"vehicle_id": 1, "fly": True, "duration_s": 10}),
]


@pytest.fixture
def open_client(tmp_path):
    settings = Settings(db_url=f"sqlite:///{tmp_path / 'gcs.db'}", data_dir=tmp_path / "data",
                        plan_executor="thread")
    with TestClient(create_app(settings), headers=AUTH) as c:
        yield c


@pytest.mark.parametrize(("method", "path", "body"), COMMANDS)
def test_no_token_configured_refuses_with_503(open_client, method, path, body):
    response = open_client.request(method, API + path, json=body, headers=AUTH)
    assert response.status_code == 503
    assert "GCS_API_TOKEN" in response.json()["detail"]
    assert open_client.get(f"{API}/vehicles").json()["items"] == []


@pytest.mark.parametrize(("method", "path", "body"), COMMANDS)
@pytest.mark.parametrize("headers", [{}, {"Authorization": "Bearer wrong"}, {"Authorization": "Basic abc"}])
def test_missing_or_wrong_token_is_401(client, method, path, body, headers):
    del client.headers["Authorization"]  # the fixture's default operator token
    response = client.request(method, API + path, json=body, headers=headers)
    assert response.status_code == 401, response.text
    assert response.headers["www-authenticate"] == "Bearer"
    assert "token" in response.json()["detail"] or "Authorization" in response.json()["detail"]
    assert client.get(f"{API}/vehicles").json()["items"] == []
    assert client.get(f"{API}/flights").json()["items"] == []


@pytest.mark.parametrize(
    ("body", "words"),
    [
        ({"url": "carrier-pigeon:127.0.0.1:1"}, "unknown scheme"),
        ({"url": "udpout:127.0.0.1:notaport"}, "port must be an integer"),
        ({"url": "udpout:127.0.0.1:70000"}, "port must be in 1..65535"),
        ({"url": "udpout:192.0.2.7:14550"}, "not allowed"),
        ({"url": "/dev/ttyUSB0"}, "serial devices are disabled"),
        ({"url": "udpout:127.0.0.1:14550", "signing_key_hex": "abcd"}, "64 hex digits"),
        ({"url": "udpout:127.0.0.1:14550", "signing_key_hex": "zz" * 32}, "hex digits"),
        ({"url": ""}, "at least 1 character"),
        ({"address": "udpout:127.0.0.1:14550"}, "Field required"),
    ],
)
def test_bad_vehicle_registration_is_422(client, body, words):
    response = client.post(f"{API}/vehicles", json=body, headers=AUTH)
    assert response.status_code == 422, response.text
    assert words in response.json()["detail"]
    assert client.get(f"{API}/vehicles").json()["items"] == []


def test_registration_with_token_stores_the_vehicle_without_its_key(client):
    response = client.post(f"{API}/vehicles", headers=AUTH,
                           json={"url": "udpout:127.0.0.1:9", "name": "quad", "signing_key_hex": "ab" * 32})
    assert response.status_code == 201, response.text
    body = response.json()
    assert body["signing"] is True and body["connected"] is False and "signing_key_hex" not in body
    assert client.get(f"{API}/vehicles/{body['id']}").json() == body


def test_settings_dependency_can_be_overridden(client, settings):
    """Resources come from dependencies, so a test (or an embedding app) can swap them."""
    from gcs.api.deps import get_settings

    client.app.dependency_overrides[get_settings] = lambda: settings.model_copy(update={"api_token": None})
    try:
        response = client.post(f"{API}/vehicles", json={"url": "udpout:127.0.0.1:9"}, headers=AUTH)
        assert response.status_code == 503
    finally:
        client.app.dependency_overrides.clear()
    assert client.post(f"{API}/vehicles", json={"url": "udpout:127.0.0.1:9"}, headers=AUTH).status_code == 201
