"""The console's own routes, in-process (real app and lifespan): the page, its static files,
the shipped-scenario endpoints."""

from __future__ import annotations

import json
import re
from importlib import resources

import pytest
from fastapi.testclient import TestClient

from gcs.api.main import create_app
from gcs.settings import Settings

SCENARIOS = sorted(p.name[:-5] for p in resources.files("gcs").joinpath("scenarios").iterdir()
                   if p.name.endswith(".json"))


@pytest.fixture
def client(tmp_path):
    settings = Settings(db_url=f"sqlite:///{tmp_path / 'gcs.db'}", data_dir=tmp_path / "data",
                        api_token="console-token", plan_executor="thread")
    with TestClient(create_app(settings), headers={"Authorization": "Bearer console-token"}) as c:
        yield c


def test_the_page_and_every_file_it_loads_are_served(client):
    page = client.get("/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    for src in ["/static/vendor/leaflet/leaflet.css", "/static/console.css",
                "/static/vendor/leaflet/leaflet.js", "/static/app.js"]:
        assert f'"{src}"' in page.text
        r = client.get(src)
        assert r.status_code == 200 and len(r.content) > 500, src
    for module in ["api.js", "mapview.js", "flightview.js", "team.js", "teampanel.js"]:
        assert f'"./{module}"' in client.get("/static/app.js").text
        assert client.get(f"/static/{module}").headers["content-type"].startswith("text/javascript")
    # every module the page's modules import is served
    for module in ["mapview.js", "teampanel.js"]:
        for imported in re.findall(r'from "\./([a-z]+\.js)"', client.get(f"/static/{module}").text):
            assert client.get(f"/static/{imported}").status_code == 200, (module, imported)
    assert client.get("/static/vendor/leaflet/LICENSE").text.startswith("BSD 2-Clause License")
    assert client.get("/static/vendor/leaflet/images/layers.png").content[:4] == b"\x89PNG"


def test_static_files_stay_inside_the_static_folder(client):
    for path in ["/static/../api/main.py", "/static/%2e%2e/api/main.py", "/static/missing.js"]:
        assert client.get(path).status_code == 404, path


def test_scenarios_are_listed_and_each_is_a_valid_mission(client):
    listed = client.get("/api/v1/scenarios").json()["items"]
    assert [s["name"] for s in listed] == SCENARIOS and len(SCENARIOS) >= 20
    for item in listed:
        body = client.get(item["link"]).json()
        expected = json.loads(resources.files("gcs").joinpath("scenarios", f"{item['name']}.json").read_text())
        assert body == expected and item["title"] == expected["name"]
    created = client.post("/api/v1/missions", json=client.get("/api/v1/scenarios/detection-2-beta").json())
    assert created.status_code == 201, created.text


def test_an_unknown_or_malformed_scenario_name_is_refused_readably(client):
    r = client.get("/api/v1/scenarios/no-such-scenario")
    assert r.status_code == 404
    assert "no shipped scenario named 'no-such-scenario'" in r.json()["detail"]
    assert "detection-2-beta" in r.json()["detail"]
    r = client.get("/api/v1/scenarios/.hidden")
    assert r.status_code == 422 and "name" in r.json()["detail"]
