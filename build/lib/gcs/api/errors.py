"""The one exception hierarchy of the service, and its HTTP rendering.

::

    ServiceError            anything the API refuses; rendered as {"detail": message, "code": code}
    ├── NotFound            404: unknown mission, job, plan, vehicle, flight
    ├── Conflict            409: the resource is in the wrong state (unplanned mission, busy vehicle)
    ├── InvalidInput        422: a body that parses but is wrong (bad mission, bad scan)
    ├── Unauthorized        401: missing, malformed, unknown or revoked credential
    ├── Forbidden           403: a credential without the scope the endpoint needs
    ├── Unavailable         503: a capability switched off (no token configured) or a link down
    │   ├── DatabaseBusy    503 + Retry-After: no database connection free within the pool timeout
    │   └── DatabaseDown    503 + Retry-After: the database refused or dropped the connection
    └── TooLarge            413: a request body over ``Settings.max_body_bytes``

Request bodies that do not parse (malformed JSON, wrong types) are FastAPI's
``RequestValidationError``; :func:`install_handlers` renders those as 422 with one
``message`` naming every field. SQLAlchemy's pool timeout and connection errors become
``DatabaseBusy`` and ``DatabaseDown``; anything else unexpected is a JSON 500
(``{"detail": ..., "code": "internal"}``), never a plain-text page.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy import exc as sa_exc

log = logging.getLogger(__name__)


class ServiceError(Exception):
    """Base of every error the API answers with a 4xx/5xx and a message."""

    status_code = 400
    code = "bad_request"
    retry_after_s: int | None = None  # sent as Retry-After when set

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


class Forbidden(ServiceError):
    status_code = 403
    code = "forbidden"


class Unavailable(ServiceError):
    status_code = 503
    code = "unavailable"


class DatabaseBusy(Unavailable):
    code = "database_busy"
    retry_after_s = 1


class DatabaseDown(Unavailable):
    code = "database_unavailable"
    retry_after_s = 5


class TooLarge(ServiceError):
    status_code = 413
    code = "too_large"


def database_error(exc: sa_exc.SQLAlchemyError) -> ServiceError | None:
    """The 503 a database failure deserves (pool exhausted, server down), or None for a bug."""
    if isinstance(exc, sa_exc.TimeoutError):
        return DatabaseBusy(f"the service is busy: no database connection free ({exc.args[0]}); retry")
    if isinstance(exc, sa_exc.OperationalError | sa_exc.InterfaceError) or (
        isinstance(exc, sa_exc.DBAPIError) and exc.connection_invalidated
    ):
        reason = str(getattr(exc, "orig", None) or exc).strip().splitlines()[0]
        if "database is locked" in reason:  # SQLite's busy timeout ran out: a busy database
            return DatabaseBusy(f"the service is busy: {reason}; retry")
        return DatabaseDown(f"the database is unavailable: {reason}")
    return None


def error_response(exc: ServiceError) -> JSONResponse:
    body: dict[str, Any] = {"detail": exc.message, "code": exc.code}
    if exc.errors:
        body["errors"] = exc.errors
    headers: dict[str, str] = {}
    if isinstance(exc, Unauthorized):
        headers["WWW-Authenticate"] = "Bearer"
    if exc.retry_after_s is not None:
        headers["Retry-After"] = str(exc.retry_after_s)
    return JSONResponse(body, status_code=exc.status_code, headers=headers or None)


def _service_error(_request: Request, exc: Exception) -> JSONResponse:
    if not isinstance(exc, ServiceError):  # registered for ServiceError only
        raise exc
    return error_response(exc)


def _database_error(request: Request, exc: Exception) -> JSONResponse:
    if not isinstance(exc, sa_exc.SQLAlchemyError):  # registered for this type only
        raise exc
    mapped = database_error(exc)
    if mapped is None:
        return _internal_error(request, exc)
    log.warning("%s %s: %s", request.method, request.url.path, mapped.message)
    if isinstance(mapped, DatabaseDown):  # kept answers stop too: what the database held is in doubt
        services = getattr(request.app.state, "services", None)
        if services is not None:
            services.generations.bump_all()
    return error_response(mapped)


def _internal_error(request: Request, exc: Exception) -> JSONResponse:
    log.error("%s %s failed", request.method, request.url.path, exc_info=exc)
    return JSONResponse({"detail": f"internal error ({type(exc).__name__}); see the service log",
                         "code": "internal"}, status_code=500)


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
    """Render ServiceError, request-validation and database errors as JSON with a clear message."""
    app.add_exception_handler(ServiceError, _service_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(sa_exc.SQLAlchemyError, _database_error)
    app.add_exception_handler(Exception, _internal_error)
