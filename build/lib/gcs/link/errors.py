"""The one exception hierarchy of ``gcs.link`` (docs/architecture.md#the-link-to-a-vehicle).

::

    LinkError                   anything the link layer refuses or cannot do
    ├── ConnectionLost          the transport failed, or no heartbeat within the timeout
    ├── CommandDenied           a COMMAND_ACK with a negative MAV_RESULT
    ├── CommandTimeout          no (final) COMMAND_ACK after every retry
    ├── ModeChangeRejected      the vehicle refused or ignored a mode change
    ├── UnexpectedMode          the vehicle is in another mode than the one required
    ├── MissionUploadError      the mission protocol ended in a negative MISSION_ACK or timed out
    ├── PreflightError          the vehicle is not in a state to start a flight
    │   ├── NotReadyToArm       pre-arm checks still failing when the readiness wait ran out
    │   ├── MissingTelemetry    a message the link asked for never arrived
    │   └── PlanExceedsLimits   the plan needs more than the vehicle's own limits allow
    ├── PhaseTimeout            a flight phase (climb, go to start) did not complete in time
    ├── ParameterError          the parameter protocol failed
    │   ├── ParameterNotFound   no PARAM_VALUE for a name after every retry (or PARAM_ERROR)
    │   └── ParameterSetFailed  PARAM_SET not echoed, or echoed with another value
    └── OperatorCommandFailed   an operator command was accepted but its effect not seen in time

Bad arguments (a malformed connection string, a rate <= 0) raise ``ValueError``
with the expected and the actual value, because they are caller bugs, not link events.
"""

from __future__ import annotations


class LinkError(Exception):
    """Base class of every error raised by ``gcs.link``."""


class ConnectionLost(LinkError):
    """The transport failed, or the vehicle's heartbeat was not heard in time."""


class CommandDenied(LinkError):
    """The vehicle answered a COMMAND_LONG with a negative result.

    ``command`` is the MAV_CMD number, ``result`` the MAV_RESULT number, ``attempt``
    which send was answered (a refused retry of a non-idempotent command such as a
    takeoff often means the first one was executed and only its ack was lost).
    """

    def __init__(
        self, command: int, result: int, *, name: str | None = None, attempt: int = 0,
        reasons: tuple[str, ...] = (),
    ) -> None:
        self.command = command
        self.result = result
        self.attempt = attempt  # 0: the first send; > 0: a retry (the first may have been executed)
        self.reasons = reasons  # the vehicle's STATUSTEXT lines around the refusal
        label = name or f"command {command}"
        said = "; vehicle says: " + " | ".join(reasons) if reasons else ""
        super().__init__(f"{label} denied by the vehicle: {mav_result_name(result)} ({result}){said}")


class CommandTimeout(LinkError):
    """No COMMAND_ACK (or no final one after IN_PROGRESS) arrived after every retry."""

    def __init__(self, command: int, *, attempts: int, timeout_s: float, name: str | None = None) -> None:
        self.command = command
        self.attempts = attempts
        label = name or f"command {command}"
        super().__init__(
            f"{label}: no COMMAND_ACK after {attempts} attempt(s) of {timeout_s:.2f} s each"
        )


class ModeChangeRejected(LinkError):
    """The vehicle refused the mode change, or its heartbeat never showed the new mode."""

    def __init__(self, mode: str, reason: str) -> None:
        self.mode = mode
        self.reason = reason
        super().__init__(f"mode change to {mode} rejected: {reason}")


class UnexpectedMode(LinkError):
    """The vehicle is not in the mode an operation requires."""

    def __init__(self, expected: str, actual: str) -> None:
        self.expected = expected
        self.actual = actual
        super().__init__(f"vehicle in mode {actual}, expected {expected}")


class MissionUploadError(LinkError):
    """The mission upload failed; ``result`` is the MAV_MISSION_RESULT, or None on a timeout."""

    def __init__(self, message: str, *, result: int | None = None) -> None:
        self.result = result
        super().__init__(message)


class PreflightError(LinkError):
    """The vehicle is not ready to fly (no position estimate, already flying in another mode...)."""


class NotReadyToArm(PreflightError):
    """The vehicle's pre-arm checks did not pass within the wait; ``reasons`` are its STATUSTEXTs."""

    def __init__(self, message: str, *, reasons: tuple[str, ...] = ()) -> None:
        self.reasons = reasons
        said = "; vehicle says: " + " | ".join(reasons) if reasons else ""
        super().__init__(message + said)


class MissingTelemetry(PreflightError):
    """Messages the link asked for (and relies on) did not arrive; ``missing`` names them."""

    def __init__(self, missing: tuple[str, ...], *, timeout_s: float) -> None:
        self.missing = missing
        super().__init__(
            f"the vehicle did not send {', '.join(missing)} within {timeout_s:.1f} s of being asked "
            "(SET_MESSAGE_INTERVAL / REQUEST_DATA_STREAM); check its stream-rate parameters and the link"
        )


_MAV_RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
    7: "COMMAND_LONG_ONLY",
    8: "COMMAND_INT_ONLY",
}


def mav_result_name(result: int) -> str:
    """The MAV_RESULT enum name of ``result`` ("UNKNOWN" for values outside the enum)."""
    return _MAV_RESULT_NAMES.get(result, "UNKNOWN")


class PhaseTimeout(LinkError):
    """A flight phase did not reach its goal in time (``phase``, ``timeout_s``)."""

    def __init__(self, phase: str, timeout_s: float, detail: str) -> None:
        self.phase = phase
        self.timeout_s = timeout_s
        super().__init__(f"{phase} not done after {timeout_s:.1f} s: {detail}")


class PlanExceedsLimits(PreflightError):
    """The plan's certificate exceeds what the vehicle's parameters allow (``violations``, one line each)."""

    def __init__(self, message: str, *, violations: tuple[str, ...] = ()) -> None:
        self.violations = violations
        super().__init__(message)


class ParameterError(LinkError):
    """Base class of the parameter protocol's errors; ``name`` is the parameter."""

    def __init__(self, name: str, message: str) -> None:
        self.name = name
        super().__init__(message)


class ParameterNotFound(ParameterError):
    """The vehicle did not report parameter ``name`` (no PARAM_VALUE after every retry, or a PARAM_ERROR)."""

    def __init__(self, name: str, *, attempts: int, timeout_s: float, detail: str = "") -> None:
        self.attempts = attempts
        why = detail or f"no PARAM_VALUE after {attempts} PARAM_REQUEST_READ of {timeout_s:.2f} s each"
        super().__init__(name, f"parameter {name} not found on the vehicle: {why}")


class ParameterSetFailed(ParameterError):
    """PARAM_SET of ``name`` to ``requested`` was not echoed, or the echo read back ``actual``."""

    def __init__(self, name: str, *, requested: float, actual: float | None, detail: str = "") -> None:
        self.requested = requested
        self.actual = actual
        got = "no PARAM_VALUE echo" if actual is None else f"the vehicle reads back {actual:g}"
        super().__init__(name, f"setting {name} to {requested:g} failed: {got}" + (f" ({detail})" if detail else ""))


class OperatorCommandFailed(LinkError):
    """An operator command (take-off, land, ...) was accepted but its effect was not seen in time."""

    def __init__(self, action: str, detail: str) -> None:
        self.action = action
        super().__init__(f"{action}: {detail}")
