"""Fixtures shared by every test directory.

``make_fake`` starts FakeAutopilots on a free loopback port and stops them all at
teardown. A directory that needs other defaults (time scale, boot delay, vehicle
parameters) overrides the ``fake_options`` fixture in its own conftest.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest

from sitl_fixtures import FakeAutopilot

FakeOptions = Callable[[str, dict[str, Any]], dict[str, Any]]


@pytest.fixture
def fake_options() -> FakeOptions:
    """``(flavor, options) -> options``: the keyword arguments make_fake passes on (here as given)."""
    return lambda flavor, options: options


@pytest.fixture
def make_fake(fake_options: FakeOptions) -> Iterator[Callable[..., FakeAutopilot]]:
    """Factory of started fakes (``make_fake(flavor="px4", **options)``), all stopped at teardown."""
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
