"""Text the service stores must be printable: no NUL, no control characters, no lone surrogates.

PostgreSQL refuses NUL in text outright (a 500 before this check) and SQLite stores
it silently, so every JSON request body is checked once, before its route runs, on
every backend alike: a string anywhere in it (a mission's name, a vehicle's name or
URL, any key) with a character of Unicode category Cc (C0/C1 controls, NUL, tab,
newline, DEL) or Cs (an unpaired surrogate from a ``\\ud800`` escape) is a 422 naming
the field and the character. One exception: a file's text sent as a string under the key
``content`` (POST /missions/import) may hold tabs and line breaks; it is parsed, never stored.
"""

from __future__ import annotations

import unicodedata
from collections.abc import Iterator
from typing import Any

from starlette.requests import HTTPConnection, Request

from gcs.api.errors import InvalidInput

_REFUSED = {"Cc": "control character", "Cs": "unpaired surrogate"}
_MAX_REPORTED = 20
_FILE_TEXT_KEY = "content"  # a file's text: tabs and line breaks allowed
_LAYOUT = "\t\n\r"


def bad_text(value: Any, path: tuple[str | int, ...] = ("body",)) -> Iterator[tuple[str, str]]:
    """``(field, reason)`` for every string in the JSON value ``value`` holding a refused character."""
    if isinstance(value, str):
        reason = _first_refused(value, allowed=_LAYOUT if path[-1] == _FILE_TEXT_KEY else "")
        if reason is not None:
            yield ".".join(str(p) for p in path), reason
    elif isinstance(value, dict):
        for key, item in value.items():
            key_reason = _first_refused(str(key))
            if key_reason is not None:
                yield ".".join(str(p) for p in (*path, key)), f"key {key_reason}"
            yield from bad_text(item, (*path, key))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            yield from bad_text(item, (*path, index))


def _first_refused(text: str, *, allowed: str = "") -> str | None:
    if text.isprintable():  # fast path: no Cc/Cs (nor Zl/Zp/Cf, which are allowed below)
        return None
    for position, char in enumerate(text):
        if char in allowed:
            continue
        category = unicodedata.category(char)
        if category in _REFUSED:
            return f"{_REFUSED[category]} U+{ord(char):04X} at position {position} is not allowed in text"
    return None


async def refuse_control_text(conn: HTTPConnection) -> None:
    """App-wide dependency: 422 for a JSON body with a refused character in any string.

    FastAPI has already read and parsed the body (cached on the request), so this
    costs one walk over it; websockets and bodiless requests pass untouched.
    """
    if not isinstance(conn, Request) or conn.method in ("GET", "HEAD", "OPTIONS", "DELETE"):
        return
    content_type = conn.headers.get("content-type", "")
    if content_type and "json" not in content_type:  # no content type: FastAPI reads JSON too
        return
    body = await conn.body()
    if not body:
        return
    try:
        value = await conn.json()
    except ValueError:
        return  # FastAPI's own validation answers malformed JSON
    errors = [{"field": field, "reason": reason} for field, reason in bad_text(value)]
    if errors:
        shown = "; ".join(f"{e['field']}: {e['reason']}" for e in errors[:_MAX_REPORTED])
        raise InvalidInput(f"invalid text: {shown}", errors=errors[:_MAX_REPORTED])
