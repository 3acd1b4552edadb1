"""Vehicle URLs in canonical form, so that one endpoint is one vehicle whatever its spelling.

``udpout:localhost:14651``, ``udpout:127.0.0.1:14651`` and ``UDPOUT:127.0.0.1:14651`` are
one vehicle: :func:`canonical_url` turns each into ``udpout:127.0.0.1:14651`` (scheme
lowercased, ``udp`` spelled ``udpin``, host names resolved to their address, IPv6 in brackets).
:func:`check_url` adds the service's policy: allowed hosts, serial devices, and never the
service's own HTTP port.
"""

from __future__ import annotations

import ipaddress
import os
import socket
from collections.abc import Iterable
from dataclasses import dataclass

from gcs.link import Endpoint, parse_connection_string

_TCP_LISTEN = "0A"  # /proc/net/tcp state of a listening socket


@dataclass(frozen=True)
class CheckedUrl:
    canonical: str
    endpoint: Endpoint


def canonical_host(host: str) -> str:
    """An IP literal in its compressed form; a name resolved to its first address
    (IPv4 first, so ``localhost`` is ``127.0.0.1``). ValueError when it does not resolve."""
    try:
        return ipaddress.ip_address(host).compressed
    except ValueError:
        pass
    for family in (socket.AF_INET, socket.AF_INET6):
        try:
            infos = socket.getaddrinfo(host, None, family, socket.SOCK_DGRAM)
        except (socket.gaierror, UnicodeError):
            continue
        if infos:
            return ipaddress.ip_address(infos[0][4][0]).compressed
    raise ValueError(f"host {host!r} does not resolve to an address")


def canonical_url(url: str) -> CheckedUrl:
    """The canonical spelling of ``url``; ValueError naming what is wrong."""
    if not isinstance(url, str):
        raise ValueError(f"connection string must be a string, got {type(url).__name__}")
    bad = next((c for c in url if c.isspace() or not c.isprintable()), None)
    if bad is not None:
        raise ValueError(f"connection string {url!r} contains whitespace or a control character ({bad!r})")
    endpoint = parse_connection_string(url)
    if endpoint.kind == "serial":
        return CheckedUrl(f"serial:{endpoint.device}:{endpoint.baud}", endpoint)
    host = canonical_host(endpoint.host)
    text = f"[{host}]" if ":" in host else host
    return CheckedUrl(f"{endpoint.kind}:{text}:{endpoint.port}", Endpoint(kind=endpoint.kind, host=host,
                                                                          port=endpoint.port))


def same_url(a: str, b: str) -> bool:
    """True when two stored URLs name one endpoint (stored rows may predate canonical URLs)."""
    try:
        return canonical_url(a).canonical == canonical_url(b).canonical
    except ValueError:
        return a == b


def check_url(url: str, *, allowed_hosts: Iterable[str], allow_serial: bool,
              own_ports: Iterable[int] = ()) -> CheckedUrl:
    """``url`` canonical and allowed by the policy; ValueError naming the problem.
    A host name is resolved only once the policy allows it (no lookups of arbitrary names)."""
    if isinstance(url, str) and not any(c.isspace() or not c.isprintable() for c in url):
        endpoint = parse_connection_string(url)
        if endpoint.kind == "serial" and not allow_serial:
            raise ValueError("serial devices are disabled (set GCS_ALLOW_SERIAL=true)")
        if endpoint.kind != "serial":
            _check_host(endpoint.host, list(allowed_hosts))
    checked = canonical_url(url)
    endpoint = checked.endpoint
    if endpoint.kind != "serial" and endpoint.port in set(own_ports) and _is_local(endpoint.host):
        raise ValueError(f"{checked.canonical} is the service's own HTTP port, not a vehicle")
    return checked


def _check_host(host: str, allowed: list[str]) -> None:
    if host in allowed:
        return
    try:
        literal = ipaddress.ip_address(host).compressed
    except ValueError:
        literal = None
    permitted = set()
    for name in allowed:
        try:
            permitted.add(ipaddress.ip_address(name).compressed)
        except ValueError:
            continue
    if literal is None or literal not in permitted:
        raise ValueError(f"host {host!r} is not allowed; allowed hosts are {allowed} (GCS_VEHICLE_HOSTS)")


def _is_local(host: str) -> bool:
    address = ipaddress.ip_address(host)
    return address.is_loopback or address.is_unspecified or host in _local_addresses()


def _local_addresses() -> set[str]:
    try:
        return {str(info[4][0]) for info in socket.getaddrinfo(socket.gethostname(), None)}
    except OSError:
        return set()


def listening_ports(extra: Iterable[int] = ()) -> set[int]:
    """The TCP ports this process listens on (Linux ``/proc``; elsewhere only ``extra``)."""
    ports = {p for p in extra if p}
    try:
        inodes = set()
        for fd in os.listdir("/proc/self/fd"):
            try:
                target = os.readlink(f"/proc/self/fd/{fd}")
            except OSError:  # closed meanwhile (the listing's own descriptor, for one)
                continue
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
        for table in ("/proc/net/tcp", "/proc/net/tcp6"):
            with open(table) as f:
                next(f)
                for line in f:
                    fields = line.split()
                    if fields[3] == _TCP_LISTEN and fields[9] in inodes:
                        ports.add(int(fields[1].rsplit(":", 1)[1], 16))
    except (OSError, StopIteration, IndexError, ValueError):
        pass
    return ports
