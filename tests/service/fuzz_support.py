"""What the two fuzz files share (``test_fuzz.py``, the default run's; ``test_fuzz_more.py``, the slow
remainder's): the schema and the check that no request gets a 5xx (the running app of each backend they
send to is ``running_app``, tests/service/conftest.py).

In-process ASGI calls against an app whose lifespan runs (job runner, fleet; a real SQLite
file, then a real PostgreSQL database); vehicle URLs are limited to loopback hosts by the
service's own policy."""

from __future__ import annotations

import schemathesis
from fastapi.testclient import TestClient
from hypothesis import Phase
from service_helpers import AUTH, TOKEN

from gcs.api.main import create_app
from gcs.settings import Settings

# per operation: a few generated cases in the default run (both backends, test_fuzz.py); in the slow
# remainder more, and schemathesis's coverage phase too (test_fuzz_more.py: its boundary cases, attached
# as explicit examples; running them would be most of the default run's fuzzing, and building them costs
# 3-4 s of CPU at collection, which is why that file is not collected when the slow tests are not selected).
# The examples are derived from each test's name (derandomize), the same on every run
MAX_EXAMPLES = 3
MAX_EXAMPLES_SLOW = 15
DEFAULT_PHASES = (Phase.generate, Phase.shrink)  # no Phase.explicit: no coverage cases


# The schema is read at collection time (schemathesis parametrizes one test per operation)
# from an app that is never started (its OpenAPI document, not a request: a request would run
# the lifespan and migrate the default database, from every xdist worker at once); the requests
# go to the running app of each backend.
schema = schemathesis.openapi.from_dict(create_app(Settings(api_token=TOKEN)).openapi())


def no_server_error(case, client: TestClient) -> None:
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
