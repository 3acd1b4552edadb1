"""Fixtures of the service tests: settings on a temporary SQLite file, an in-process
client (the lifespan runs: real database, real job runner, real links)."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient
from service_helpers import TOKEN

from gcs.api.main import create_app
from gcs.settings import Settings


@pytest.fixture
def settings(tmp_path: Any) -> Settings:
    return Settings(db_url=f"sqlite:///{tmp_path / 'gcs.db'}", data_dir=tmp_path / "data",
                    api_token=TOKEN, plan_executor="thread", stream_interval_s=0.1)


@pytest.fixture
def client(settings: Settings) -> Any:
    with TestClient(create_app(settings)) as c:
        yield c
