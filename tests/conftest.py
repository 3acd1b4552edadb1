"""Suite-wide plugins, hooks and fixtures.

- ``make_fake``: started FakeAutopilots, stopped at teardown (its defaults: ``fake_options``).
- ``tests.stall_reruns``: a test reruns only for a measured machine stall, and every rerun is
  reported; pytest's ``pytester``, which its own test uses.
- How pytest-xdist shares the tests between its workers. `make test` runs the suite on several
  xdist workers (``-n``, ``--dist loadgroup``). Every test file is one group by default: its
  tests run in file order on one worker, so module fixtures (a plan computed once, a server, a
  booted SITL) are made once and tests that hand a vehicle on to the next keep doing so. A file
  whose tests are independent spreads them further with ``xdist_spread``:
  ``pytestmark = pytest.mark.xdist_spread("running_app")`` makes one group per value of that
  parameter, ``xdist_spread()`` one group per test. A conftest may also give an item its own
  ``xdist_group`` (tests/flight groups its flights by vehicle). The groups start longest first
  (``tests/durations.json``, see ``tests/cpu_meter.py``).
"""


from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from sitl_fixtures import FakeAutopilot

pytest_plugins = ["tests.stall_reruns", "tests.cpu_meter", "pytester"]

ROOT = Path(__file__).resolve().parent


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers",
        "xdist_spread(param=None): let this file's tests run on several xdist workers, one group "
        "per value of the named parameter (or per test without one)",
    )


@pytest.hookimpl(trylast=True)  # after the conftests that set groups of their own
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("xdist_group") is not None:
            continue
        group = item.path.relative_to(ROOT).as_posix()
        spread = item.get_closest_marker("xdist_spread")
        if spread is not None:
            param = spread.args[0] if spread.args else None
            callspec = getattr(item, "callspec", None)
            if param is None:
                group = item.nodeid
            elif callspec is not None and param in callspec.params:
                group = f"{group}[{callspec.params[param]}]"
        item.add_marker(pytest.mark.xdist_group(group))
    from tests.cpu_meter import longest_groups_first  # a plugin of this conftest: loaded by now

    longest_groups_first(items)


FakeOptions = Callable[[str, dict[str, Any]], dict[str, Any]]


@pytest.fixture
def fake_options() -> FakeOptions:
    """``(flavor, options) -> options``: the keyword arguments make_fake passes on (here as given)."""
    return lambda flavor, options: options


@pytest.fixture
def make_fake(fake_options: FakeOptions) -> Iterator[Callable[..., FakeAutopilot]]:
    """Factory of started fakes (``make_fake(flavor="px4", **options)``), all stopped at teardown.

    On a free loopback port; a directory that needs other defaults (time scale, boot delay,
    vehicle parameters) overrides ``fake_options`` in its own conftest.
    """
    fakes: list[FakeAutopilot] = []

    def make(flavor: str = "px4", **options: Any) -> FakeAutopilot:
        options.setdefault("listen", "udpin:127.0.0.1:0")
        fake = FakeAutopilot(flavor=flavor, **fake_options(flavor, options))
        fake.start()
        fakes.append(fake)
        return fake

    yield make
    for fake in fakes:
        fake.stop()
