"""Property-based fuzzing of the whole API from its own OpenAPI spec (schemathesis): for
every operation, generated requests (valid and invalid bodies, paths, queries, with the
token so the vehicle endpoints are exercised past authentication) never get a 5xx.

In-process ASGI calls against an app whose lifespan runs (job runner, fleet; a real SQLite
file, then a real PostgreSQL database); vehicle URLs are limited to loopback hosts by the
service's own policy."""

from __future__ import annotations

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, Phase, settings
from service_helpers import AUTH, BACKENDS, TOKEN, planned_mission, small_mission

from gcs.api.main import create_app
from gcs.settings import Settings

# fuzzing: the database matters; the two backends fuzz on two xdist workers at once
pytestmark = [pytest.mark.both_backends, pytest.mark.xdist_spread("running_app")]

# per operation: a few generated cases in the default run (both backends); in the slow remainder more,
# and schemathesis's coverage phase too (its boundary cases, attached as explicit examples: building them
# costs every xdist worker seconds at collection, and running them most of the default run's fuzzing).
# The examples are derived from each test's name (derandomize), the same on every run
MAX_EXAMPLES = 3
MAX_EXAMPLES_SLOW = 15
DEFAULT_PHASES = (Phase.generate, Phase.shrink)  # no Phase.explicit: no coverage cases


# The schema is read at collection time (schemathesis parametrizes one test per operation)
# from an app that is never started (its OpenAPI document, not a request: a request would run
# the lifespan and migrate the default database, from every xdist worker at once); the requests
# go to the running app of each backend.
schema = schemathesis.openapi.from_dict(create_app(Settings(api_token=TOKEN)).openapi())


@pytest.fixture(scope="module", params=BACKENDS)
def running_app(request, tmp_path_factory):
    """The app with its lifespan running, once per backend (SQLite file, PostgreSQL database)."""
    tmp = tmp_path_factory.mktemp("fuzz")
    if request.param == "sqlite":
        db_url = f"sqlite:///{tmp / 'gcs.db'}"
    else:
        db_url = request.getfixturevalue("postgres_server").new_database()
    app = create_app(Settings(db_url=db_url, data_dir=tmp / "data", api_token=TOKEN, plan_executor="thread"))
    with TestClient(app, headers=AUTH) as client:
        planned_mission(client, small_mission())  # mission 1 exists, with a plan and a map
        yield client


def _no_server_error(case, client: TestClient) -> None:
    # sent through the running app's own client: ``case.call(app=...)`` would start a lifespan of
    # its own for every call, a second service on the same database (a second replica, on PostgreSQL)
    kwargs = case.as_transport_kwargs(base_url=str(client.base_url), headers=AUTH)
    body = kwargs.pop("data", None)
    if isinstance(body, (bytes, str)):
        kwargs["content"] = body
    elif body is not None:
        kwargs["data"] = body
    kwargs.pop("timeout", None)
    kwargs.pop("verify", None)
    cookies = kwargs.pop("cookies", None)
    if cookies:  # per request, as a header (httpx keeps cookies= on the client only)
        kwargs["headers"] = {**kwargs.get("headers", {}), "Cookie": "; ".join(f"{k}={v}" for k, v in cookies.items())}
    response = client.request(**kwargs)
    assert response.status_code < 500, (case.method, case.formatted_path, case.body, response.text)


@schema.parametrize()
@settings(max_examples=MAX_EXAMPLES, deadline=None, derandomize=True, phases=DEFAULT_PHASES,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
def test_no_server_errors(case, running_app):
    _no_server_error(case, running_app)


@pytest.mark.slow
@schema.parametrize()
@settings(max_examples=MAX_EXAMPLES_SLOW, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
def test_no_server_errors_with_more_examples(case, running_app):
    _no_server_error(case, running_app)


@pytest.mark.parametrize("path", ["/api/v1/campaigns/\u00b2/cancel", "/api/v1/missions/\u0663/plan",
                                  "/api/v1/jobs/\uff11/cancel"])
def test_an_id_in_non_ascii_digits_is_refused_and_audited(path: str, running_app: TestClient) -> None:
    """"\u00b2" (superscript two) is a digit to ``str.isdigit`` but not to ``int``: found by the fuzzer as a
    500 in the audit trail. The route refuses it (422) and the audit row keeps the path as it came."""
    response = running_app.post(path)
    assert response.status_code == 422, response.text
    last = running_app.get("/api/v1/audit", params={"limit": 1}).json()["total"]
    (row,) = running_app.get("/api/v1/audit", params={"limit": 1, "offset": last - 1}).json()["items"]
    assert (row["path"], row["status"]) == (path, 422), row
