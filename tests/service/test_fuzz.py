"""Property-based fuzzing of the whole API from its own OpenAPI spec (schemathesis): for
every operation, generated requests (valid and invalid bodies, paths, queries, with the
token so the vehicle endpoints are exercised past authentication) never get a 5xx.

In-process ASGI calls against an app whose lifespan runs (real SQLite file, job runner,
fleet); vehicle URLs are limited to loopback hosts by the service's own policy."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from service_helpers import AUTH, TOKEN, planned_mission, small_mission

from gcs.api.main import create_app
from gcs.settings import Settings

MAX_EXAMPLES = 15

# The schema is read at collection time (schemathesis parametrizes one test per
# operation); the app's lifespan only starts in the fixture below.
_TMP = Path(tempfile.mkdtemp(prefix="gcs-fuzz-"))
_APP = create_app(Settings(db_url=f"sqlite:///{_TMP / 'gcs.db'}", data_dir=_TMP / "data", api_token=TOKEN,
                           plan_executor="thread"))
schema = schemathesis.openapi.from_asgi("/openapi.json", _APP)


@pytest.fixture(scope="module", autouse=True)
def running_app():
    with TestClient(_APP) as client:
        planned_mission(client, small_mission())  # mission 1 exists, with a plan and a map
        yield
    shutil.rmtree(_TMP, ignore_errors=True)


@schema.parametrize()
@settings(max_examples=MAX_EXAMPLES, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
def test_no_server_errors(case):
    response = case.call(headers=AUTH)
    assert response.status_code < 500, (case.method, case.formatted_path, case.body, response.text)
