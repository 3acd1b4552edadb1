"""The one exception hierarchy of the service, and its HTTP rendering.

::

    ServiceError            anything the API refuses; rendered as {"detail": message, "code": code}
    ├── NotFound            404: unknown mission, job, plan, vehicle, flight
    ├── Conflict            409: the resource is in the wrong state (unplanned mission, busy vehicle)
    ├── InvalidInput        422: a body that parses but is wrong (bad mission, bad scan)
    ├── Unauthorized        401: missing or wrong bearer token
    └── Unavailable         503: a capability switched off (no token configured) or a link down

Request bodies that do not parse (malformed JSON, wrong types) are FastAPI's
``RequestValidationError``; :func:`install_handlers` renders those as 422 with one
``message`` naming every field.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse


class ServiceError(Exception):
    """Base of every error the API answers with a 4xx/5xx and a message."""

    status_code = 400
    code = "bad_request"

    def __init__(self, message: str, *, errors: list[dict[str, Any]] | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.errors = errors or []


class NotFound(ServiceError):
    status_code = 404
    code = "not_found"


class Conflict(ServiceError):
    status_code = 409
    code = "conflict"


class InvalidInput(ServiceError):
    status_code = 422
    code = "invalid"


class Unauthorized(ServiceError):
    status_code = 401
    code = "unauthorized"


class Unavailable(ServiceError):
    status_code = 503
    code = "unavailable"


def _service_error(_request: Request, exc: Exception) -> JSONResponse:
    if not isinstance(exc, ServiceError):  # registered for ServiceError only
        raise exc
    body: dict[str, Any] = {"detail": exc.message, "code": exc.code}
    if exc.errors:
        body["errors"] = exc.errors
    headers = {"WWW-Authenticate": "Bearer"} if isinstance(exc, Unauthorized) else None
    return JSONResponse(body, status_code=exc.status_code, headers=headers)


def _validation_error(_request: Request, exc: Exception) -> JSONResponse:
    if not isinstance(exc, RequestValidationError):  # registered for this type only
        raise exc
    errors = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err.get("loc", ()))
        errors.append({"field": loc, "reason": str(err.get("msg", "invalid"))})
    message = "; ".join(f"{e['field']}: {e['reason']}" for e in errors) or "invalid request"
    return JSONResponse({"detail": message, "code": "invalid", "errors": errors}, status_code=422)


def install_handlers(app: FastAPI) -> None:
    """Render ServiceError and request-validation errors as JSON with a clear message."""
    app.add_exception_handler(ServiceError, _service_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
