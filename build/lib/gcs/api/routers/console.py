"""The operator's console: static files served at ``/``, and the shipped scenarios.

The console is plain HTML, JavaScript and CSS in ``gcs/static/`` (Leaflet vendored in
``gcs/static/vendor/leaflet/``): no build step. It is a client of the REST API and of
the websocket stream like any other; it holds no state the service does not have, so
several browsers can be open at once.

``GET /api/v1/scenarios`` lists the mission files shipped in ``gcs/scenarios/`` and
``GET /api/v1/scenarios/{name}`` returns one, ready to ``POST /api/v1/missions``.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

from fastapi import APIRouter, FastAPI
from fastapi import Path as PathParam
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel

from gcs.api.deps import PageDep
from gcs.api.errors import NotFound
from gcs.api.schemas import ErrorOut, Page

router = APIRouter(tags=["console"])

STATIC_DIR = Path(str(resources.files("gcs").joinpath("static")))
SCENARIO_DIR = Path(str(resources.files("gcs").joinpath("scenarios")))
_NAME = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$"


class ScenarioOut(BaseModel):
    name: str
    title: str
    link: str


class ScenarioPage(Page[ScenarioOut]):
    pass


def _scenario_path(name: str) -> Path:
    path = SCENARIO_DIR / f"{name}.json"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in SCENARIO_DIR.glob("*.json")))
        raise NotFound(f"no shipped scenario named {name!r}; known: {known}")
    return path


@router.get("/scenarios", response_model=ScenarioPage, responses={422: {"model": ErrorOut}})
def list_scenarios(page: PageDep) -> ScenarioPage:
    """The mission files shipped with the package (``gcs/scenarios/*.json``), by name, one
    page at a time."""
    paths = sorted(SCENARIO_DIR.glob("*.json"), key=lambda p: p.stem)
    items = []
    for path in paths[page.offset:page.offset + page.limit]:
        body = json.loads(path.read_text())
        items.append(ScenarioOut(name=path.stem, title=str(body.get("name", path.stem)),
                                 link=f"/api/v1/scenarios/{path.stem}"))
    return ScenarioPage(items=items, total=len(paths), limit=page.limit, offset=page.offset)


@router.get("/scenarios/{name}", responses={404: {"model": ErrorOut}})
def read_scenario(name: str = PathParam(pattern=_NAME)) -> dict[str, Any]:  # noqa: B008
    """One shipped mission file v1, as stored in the package."""
    return json.loads(_scenario_path(name).read_text())


def install(app: FastAPI, *, api_prefix: str) -> None:
    """Add the scenario endpoints under ``api_prefix``, the static files under ``/static``
    and the console page at ``/``."""
    app.include_router(router, prefix=api_prefix)
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

    @app.get("/", include_in_schema=False)
    def console_page() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", media_type="text/html")
