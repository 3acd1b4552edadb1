from __future__ import annotations

from pathlib import Path

import pytest

SCENARIOS = Path(__file__).resolve().parents[2] / "gcs" / "scenarios"


@pytest.fixture
def scenario_dir() -> Path:
    return SCENARIOS
