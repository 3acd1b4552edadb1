"""Where the real autopilots are for the tests, and the one rule for when they are not there.

The SITL builds live beside the checkout (``../shared/sitl``, or ``GCS_SITL_DIR``), never in a
user's clone: a test that needs them skips saying so, and fails instead under
``GCS_REQUIRE_SITL=1`` (set by ``.ci/run`` where they are present).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from sitl_fixtures import real_sitl

SITL_DIR = Path(os.environ.get("GCS_SITL_DIR", Path(__file__).resolve().parents[1].parent / "shared" / "sitl"))


# the slow suite's flights that keep several simulators busy at a speed-up for minutes (the 10-minute tracking
# flights, the team of three): one xdist group, so they fly one after another. Side by side on this 2-core
# machine (2026-12-24, ci39 and ci40) they were five simulators at once, and both 10-minute flights' first
# attempts missed 100-133 s in on simulator-clock stalls of 300-486 ms, each rerun costing its whole flight.
HEAVY_SITL_GROUP = "sitl-heavy"


def require_sitl(*flavors: str, sitl_dir: Path = SITL_DIR) -> None:
    """Skip the calling test, saying which build is missing, unless every SITL of ``flavors``
    ("px4", "ardupilot") is under ``sitl_dir``; a failure under ``GCS_REQUIRE_SITL=1``."""
    missing = [f for f in flavors if not real_sitl.binaries_present(sitl_dir, f)]  # type: ignore[arg-type]
    if missing:
        why = f"real {', '.join(missing)} SITL not found under {sitl_dir} (../shared/sitl is not in a user's clone)"
        if os.environ.get("GCS_REQUIRE_SITL") == "1":
            pytest.fail(f"{why}, but GCS_REQUIRE_SITL=1 says it must run")
        pytest.skip(why)
