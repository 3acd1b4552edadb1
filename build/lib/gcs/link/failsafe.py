"""The autopilot's own answer to a ground station that stops streaming mid-flight: hold.

A flight streams setpoints; if the ground station dies (a crash, ``kill -9``, a power cut)
nothing commands a hold, so what the vehicle does next is up to its own failsafe:

- PX4 leaves OFFBOARD when no setpoint came for ``COM_OF_LOSS_T`` (1 s) and switches to the
  mode ``COM_OBL_RC_ACT`` names. Its default, 0 (Position), flies on a pilot's sticks: with no
  RC, measured on PX4 v1.15 SIH after a ``kill -9`` of the service, the vehicle switched to
  POSCTL and sank 6 m in 8.5 s. :func:`offboard_loss_hold` sets 5 (Hold: AUTO.LOITER, which
  holds position and altitude) for the flight, unless the operator chose 3 (Return), 4 (Land)
  or 5 already, and writes the operator's value back when the flight ends. A service killed
  mid-flight cannot write it back: the vehicle keeps Hold, the safe value.
- ArduCopter in GUIDED keeps its last position target: the velocity part stops after
  ``GUID_TIMEOUT`` (3 s) and the vehicle brakes and holds there, in GUIDED. Nothing to set;
  an operator's GCS failsafe (``FS_GCS_ENABLE``, off by default) takes over after
  ``FS_GCS_TIMEOUT`` with its own action (RTL, land, ...).

See docs/operator.md#6-on-a-real-vehicle.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator

from gcs.link.connection import VehicleLink
from gcs.link.errors import ParameterError, ParameterSetFailed
from gcs.link.params import ParamClient

_log = logging.getLogger(__name__)

@contextlib.contextmanager
def offboard_loss_hold(link: VehicleLink, *, client: ParamClient | None = None) -> Iterator[str | None]:
    """For the block, a vehicle whose setpoint stream stops holds where it is (see the module).

    Yields a note naming the parameter changed (``"COM_OBL_RC_ACT 0 -> 5 (Hold)"``), or None
    when nothing needed changing (a flavour without an ``offboard_loss`` parameter, ArduCopter,
    or one already on a value the operator chose: PX4's Return, Land or Hold). Raises
    :class:`~gcs.link.errors.ParameterError` when the parameter cannot be read or set; on
    leaving the block the original value is written back (:class:`ParameterSetFailed` when
    that fails too).
    """
    loss = link.flavor.offboard_loss
    if loss is None:
        yield None
        return
    client = client or ParamClient(link)
    old = client.read(loss.name).value
    if int(old) in loss.kept:
        yield None
        return
    client.set(loss.name, loss.hold)
    _log.info("%s set from %g to %d (Hold) for the flight", loss.name, old, loss.hold)
    try:
        yield f"{loss.name} {old:g} -> {loss.hold} (Hold)"
    finally:
        error: ParameterError | None = None
        for _attempt in range(2):  # once more on a lossy link
            try:
                client.set(loss.name, old)
                _log.info("%s restored to %g", loss.name, old)
                error = None
                break
            except ParameterError as exc:
                error = exc
        if error is not None:
            raise ParameterSetFailed(loss.name, requested=old, actual=getattr(error, "actual", None),
                                     detail=f"restoring the original value after the flight (the vehicle keeps "
                                            f"{loss.hold}, Hold): {error}")
