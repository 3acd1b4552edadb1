"""Before a signed vehicle is stored: provision its key, or check that it can sign at all.

Runs in the service process, before the vehicle's own process opens its link (a UDP port is
bound by one of them at a time). With a trusted link (``provision_url``: USB, or ArduPilot
SITL's SERIAL0), the key goes to the vehicle by SETUP_SIGNING (:func:`gcs.link.provisioning.provision`:
disarmed, then proven by a packet signed with it). Without one, the vehicle is expected to
have the key already; a short probe (signed, accepting unsigned answers so it can see an
autopilot that does not sign) refuses PX4 v1.15, which has no signing.
"""

from __future__ import annotations

import logging

from gcs.api.errors import InvalidInput
from gcs.link import ConnectionLost, LinkError, VehicleLink, open_transport, provisioning
from gcs.link import signing as link_signing

log = logging.getLogger(__name__)

PROBE_HEARTBEAT_S = 3.0  # no heartbeat by then: the vehicle may be off; the link is opened anyway
PROVISION_HEARTBEAT_S = 10.0


def check_vehicle(url: str, provision_url: str | None, key: bytes) -> None:
    """Provision ``key`` over ``provision_url``, or probe ``url``; :class:`InvalidInput` (422) naming why not."""
    if provision_url is not None:
        _provision(provision_url, key)
    else:
        _probe(url, key)


def _provision(url: str, key: bytes) -> None:
    try:
        link = VehicleLink(open_transport(url))
    except (OSError, ValueError, LinkError) as exc:
        raise InvalidInput(f"body.provision_url: cannot open {url!r}: {exc}") from None
    try:
        link.start()
        link.wait_heartbeat(timeout_s=PROVISION_HEARTBEAT_S)
        provisioning.provision(link, key, timeout_s=5.0)
    except ConnectionLost as exc:
        raise InvalidInput(f"body.provision_url: {exc}") from None
    except link_signing.SigningUnsupported as exc:
        raise InvalidInput(f"body.signing: {exc}") from None
    except LinkError as exc:
        raise InvalidInput(f"body.provision_url: provisioning the signing key failed: {exc}") from None
    finally:
        link.close()
    log.info("signing key %s provisioned over %s", link_signing.key_fingerprint(key), url)


def _probe(url: str, key: bytes) -> None:
    try:
        link = VehicleLink(open_transport(url),
                           signing=link_signing.SigningConfig(key=key, allow_all_unsigned=True))
    except (OSError, ValueError, LinkError):
        return  # the vehicle's process reports the same failure, as for an unsigned link
    try:
        link.start()
        try:
            link.wait_heartbeat(timeout_s=PROBE_HEARTBEAT_S)
        except ConnectionLost:
            return
        unsigned_through = link.flavor.unsigned_through
        if unsigned_through is None:
            return
        version = provisioning.read_autopilot_version(link, timeout_s=2.0)
        if not provisioning.version_signs(version, unsigned_through):
            message = provisioning.unsupported_message(link.flavor.mode_table.autopilot, version, unsigned_through)
            raise InvalidInput(f"body.signing: {message}")
    finally:
        link.close()
