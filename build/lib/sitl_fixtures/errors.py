"""The exception hierarchy of `sitl_fixtures`.

Every error this package raises on purpose derives from `SitlError`, so a test
harness can catch the fake's own failures in one clause:

- `SitlError`: base class.
- `ConfigError` (also a `ValueError`): a bad constructor argument or connection
  string, raised before any socket is opened.
- `TransportError` (also an `OSError`): the socket could not be bound or used.
- `NotRunningError`: an operation that needs a started fake was called on a
  stopped one.
"""

from __future__ import annotations


class SitlError(Exception):
    """Base class of every error raised by `sitl_fixtures`."""


class ConfigError(SitlError, ValueError):
    """A bad argument: the message names the argument, what was expected and what was given."""


class TransportError(SitlError, OSError):
    """The listening socket could not be bound, accepted on or written to."""


class NotRunningError(SitlError, RuntimeError):
    """The fake autopilot was used before `start()` or after `stop()`."""
