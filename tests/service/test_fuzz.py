"""Property-based fuzzing of the whole API from its own OpenAPI spec (schemathesis): for
every operation, generated requests (valid and invalid bodies, paths, queries, with the
token so the vehicle endpoints are exercised past authentication) never get a 5xx
(``fuzz_support``: the schema; ``running_app`` in conftest.py: the app of each backend). ``test_fuzz_more.py`` fuzzes
with more examples and schemathesis's boundary cases in the slow remainder."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from fuzz_support import DEFAULT_PHASES, MAX_EXAMPLES, no_server_error, schema
from hypothesis import HealthCheck, settings

# fuzzing: the database matters; the two backends fuzz on two xdist workers at once
pytestmark = [pytest.mark.both_backends, pytest.mark.xdist_spread("running_app")]


@schema.parametrize()
@settings(max_examples=MAX_EXAMPLES, deadline=None, derandomize=True, phases=DEFAULT_PHASES,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
def test_no_server_errors(case, running_app):
    no_server_error(case, running_app)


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
