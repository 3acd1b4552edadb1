"""One endpoint is one vehicle whatever its spelling: canonical URLs, aliases refused (409),
whitespace and control characters refused (422), IPv6 only bracketed, never the service's
own HTTP port, and a database with aliases from before canonical URLs opens one link."""

from __future__ import annotations

import httpx
import pytest
import sqlalchemy
from fastapi.testclient import TestClient
from service_helpers import AUTH, TOKEN

from gcs.api.fleet.urls import canonical_url, check_url
from gcs.api.main import create_app
from gcs.api.server import ServiceProcess

API = "/api/v1"
HOSTS = ["127.0.0.1", "localhost", "::1"]


@pytest.mark.parametrize(("given", "canonical"), [
    ("udpout:localhost:14651", "udpout:127.0.0.1:14651"),
    ("UDPOUT:127.0.0.1:14651", "udpout:127.0.0.1:14651"),
    ("udp:127.0.0.1:14550", "udpin:127.0.0.1:14550"),
    ("udpout:[::1]:14999", "udpout:[::1]:14999"),
    ("udpout:[0:0:0:0:0:0:0:1]:14999", "udpout:[::1]:14999"),
    ("tcp:127.0.0.1:5760", "tcp:127.0.0.1:5760"),
])
def test_canonical_spelling(given, canonical):
    assert canonical_url(given).canonical == canonical


@pytest.mark.parametrize(("url", "words"), [
    ("udpout:127.0.0.1:14651\n", "whitespace or a control character"),
    ("udpout:127.0.0.1:14651 ", "whitespace or a control character"),
    (" udpout:127.0.0.1:14651", "whitespace or a control character"),
    ("udpout:127.0.0.1:146\x0051", "whitespace or a control character"),
    ("udpout:::1:14999", "must be bracketed"),
    ("udpout:::1]:14999", "must be bracketed"),
    ("udpout:no-such-host.invalid:14999", "not allowed"),
])
def test_refused_spellings(url, words):
    with pytest.raises(ValueError, match=words):
        check_url(url, allowed_hosts=HOSTS, allow_serial=False)


def test_the_services_own_port_is_refused():
    with pytest.raises(ValueError, match="service's own HTTP port"):
        check_url("tcp:localhost:8123", allowed_hosts=HOSTS, allow_serial=False, own_ports={8123})
    assert check_url("tcp:localhost:8124", allowed_hosts=HOSTS, allow_serial=False,
                     own_ports={8123}).canonical == "tcp:127.0.0.1:8124"


def test_aliases_conflict_and_the_canonical_form_is_stored(client):
    first = client.post(f"{API}/vehicles", headers=AUTH, json={"url": "udpout:localhost:14651"})
    assert first.status_code == 201, first.text
    assert first.json()["url"] == "udpout:127.0.0.1:14651"
    for alias in ("udpout:127.0.0.1:14651", "UDPOUT:localhost:14651"):
        again = client.post(f"{API}/vehicles", headers=AUTH, json={"url": alias})
        assert again.status_code == 409, again.text
        assert "already registered" in again.json()["detail"] and "udpout:127.0.0.1:14651" in again.json()["detail"]
    newline = client.post(f"{API}/vehicles", headers=AUTH, json={"url": "udpout:127.0.0.1:14652\n"})
    assert newline.status_code == 422 and "body.url" in newline.json()["detail"]
    ambiguous = client.post(f"{API}/vehicles", headers=AUTH, json={"url": "udpout:::1:14999"})
    assert ambiguous.status_code == 422 and "[::1]" in ambiguous.json()["detail"]
    v6 = client.post(f"{API}/vehicles", headers=AUTH, json={"url": "udpout:[::1]:14999"})
    assert v6.status_code == 201, v6.text
    assert v6.json()["url"] == "udpout:[::1]:14999"
    v6_alias = client.post(f"{API}/vehicles", headers=AUTH, json={"url": "udpout:[0::1]:14999"})
    assert v6_alias.status_code == 409
    urls = [v["url"] for v in client.get(f"{API}/vehicles").json()["items"]]
    assert urls == ["udpout:127.0.0.1:14651", "udpout:[::1]:14999"]


def test_a_running_service_refuses_its_own_port(tmp_path):
    with ServiceProcess(db_url=f"sqlite:///{tmp_path / 'gcs.db'}", token=TOKEN, data_dir=tmp_path / "data",
                        log_path=tmp_path / "service.log", plan_executor="thread") as service:
        port = int(service.url.rsplit(":", 1)[1])
        with httpx.Client(base_url=service.url, headers=AUTH, timeout=30) as c:
            for url in (f"tcp:127.0.0.1:{port}", f"udpout:localhost:{port}"):
                refused = c.post(f"{API}/vehicles", json={"url": url})
                assert refused.status_code == 422, refused.text
                assert "service's own HTTP port" in refused.json()["detail"]
            assert c.get(f"{API}/vehicles").json()["items"] == []


@pytest.mark.both_backends  # rows written before canonical URLs, on either database
def test_aliases_stored_before_canonical_urls_open_one_link(settings, tmp_path):
    with TestClient(create_app(settings), headers=AUTH):
        pass  # the schema, as the service makes it
    engine = sqlalchemy.create_engine(settings.db_url)  # two spellings stored by an older version
    with engine.begin() as db:
        db.execute(sqlalchemy.text("INSERT INTO vehicles (name, url, created_at) "
                                   "VALUES (:name, :url, '2026-01-01 00:00:00')"),
                   [{"name": "a", "url": "udpout:localhost:14661"}, {"name": "b", "url": "udpout:127.0.0.1:14661"}])
    engine.dispose()
    with TestClient(create_app(settings), headers=AUTH) as client:
        assert client.app.state.services.fleet.vehicle_ids() == [1]  # one link for the endpoint
        again = client.post(f"{API}/vehicles", headers=AUTH, json={"url": "udpout:127.0.0.1:14661"})
        assert again.status_code == 409
