"""The slow remainder's fuzzing of the whole API (``test_fuzz.py`` is the default run's): more generated
cases per operation, and schemathesis's coverage phase, its boundary values of every parameter and body
field. Building those cases at collection costs every xdist worker 3-4 s of CPU, so this file is not
collected where ``-m`` leaves out the slow tests (``tests/service/conftest.py``, ``pytest_ignore_collect``)."""

from __future__ import annotations

import pytest
from fuzz_support import MAX_EXAMPLES_SLOW, no_server_error, schema
from hypothesis import HealthCheck, settings

pytestmark = [pytest.mark.slow, pytest.mark.both_backends, pytest.mark.xdist_spread("running_app")]


@schema.parametrize()
@settings(max_examples=MAX_EXAMPLES_SLOW, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
def test_no_server_errors_with_more_examples(case, running_app):
    no_server_error(case, running_app)
