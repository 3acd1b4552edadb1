"""The request-body limit, enforced while the body is read (a pure ASGI middleware).

A body over ``max_bytes`` gets 413 with the service's JSON error body, and never sits
in memory whole: a ``Content-Length`` over the limit is refused before anything is
read, and a body without one (chunked) is counted as it streams in and refused at the
first chunk that passes the limit. The route never runs on a refused body.
"""

from __future__ import annotations

from collections.abc import Callable

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from gcs.api.errors import TooLarge, error_response


class _BodyTooLarge(Exception):
    """Raised inside the app's ``receive`` when the streamed body passes the limit."""


class BodyLimit:
    """``app.add_middleware(BodyLimit, max_bytes=...)``: 413 for bodies over ``max_bytes``.

    ``max_bytes`` may be a callable, read per request: the settings are only known once
    the lifespan has started, after the middleware stack is built.
    """

    def __init__(self, app: ASGIApp, *, max_bytes: int | Callable[[], int]) -> None:
        self.app = app
        self._max_bytes = max_bytes

    @property
    def max_bytes(self) -> int:
        return self._max_bytes() if callable(self._max_bytes) else self._max_bytes

    def _refusal(self, size: str, limit: int) -> TooLarge:
        return TooLarge(f"request body {size} exceeds the limit of {limit} bytes (GCS_MAX_BODY_BYTES)")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.max_bytes
        declared = _content_length(scope)
        if declared is not None and declared > limit:
            await error_response(self._refusal(f"of {declared} bytes", limit))(scope, receive, send)
            return
        received = 0
        refused = False
        started = False

        async def counting_receive() -> Message:
            nonlocal received, refused
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    refused = True
                    raise _BodyTooLarge
            return message

        async def guarded_send(message: Message) -> None:
            nonlocal started
            if refused:  # the app answered its own error for the aborted read: drop it
                return
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, counting_receive, guarded_send)
        except _BodyTooLarge:
            pass
        if refused and not started:
            await error_response(self._refusal(f"of at least {received} bytes", limit))(
                scope, receive, send)


def _content_length(scope: Scope) -> int | None:
    for name, value in scope.get("headers", ()):
        if name == b"content-length":
            try:
                return int(value)
            except ValueError:
                return None
    return None
