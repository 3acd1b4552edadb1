"""Scripted link and vehicle faults, and the gate that applies the link ones.

`Faults` is a plain mutable record the test edits while the fake runs:

- `packet_loss` (0..1): each MAVLink message is dropped with this probability,
  independently in each direction, drawn from the fake's seeded generator.
- `latency_s`: one-way delay added to every message in each direction (wall
  seconds; the round trip is twice this).
- `link_up`: False silences the link both ways until set back to True.
- `reject_arm`: True (or a reason string) makes every arm request fail.
- `reject_mode`: mode names (e.g. {"OFFBOARD"}) whose requests are refused.

All link timing is wall-clock time (the link is real even when the vehicle's
physics run faster than real time).
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import numpy as np

from sitl_fixtures.errors import ConfigError


@dataclass(kw_only=True)
class Faults:
    """The fake's scripted faults; edit the attributes at any time."""

    packet_loss: float = 0.0
    latency_s: float = 0.0
    link_up: bool = True
    reject_arm: bool | str = False
    reject_mode: set[str] = field(default_factory=set)

    def __setattr__(self, name: str, value: object) -> None:
        # Validate on assignment, in the caller's thread: a bad value never
        # reaches the vehicle loop.
        if name == "packet_loss" and not (isinstance(value, int | float) and 0.0 <= value <= 1.0):
            raise ConfigError(f"faults.packet_loss must be a number in [0, 1], got {value!r}")
        if name == "latency_s" and not (
            isinstance(value, int | float) and math.isfinite(value) and value >= 0.0
        ):
            raise ConfigError(f"faults.latency_s must be a finite number >= 0, got {value!r}")
        if name == "reject_mode" and not isinstance(value, set | frozenset):
            raise ConfigError(f"faults.reject_mode must be a set of mode names, got {value!r}")
        super().__setattr__(name, value)


T = TypeVar("T")


class LinkGate(Generic[T]):
    """Applies loss, latency and outages to one direction of the link.

    `admit(item, now_s)` either drops the item or queues it for delivery at
    now + latency; `due(now_s)` pops every item whose time has come, in order.
    """

    def __init__(self, faults: Faults, rng: np.random.Generator) -> None:
        self._faults = faults
        self._rng = rng
        self._queue: list[tuple[float, int, T]] = []
        self._order = itertools.count()
        self.dropped = 0
        self.passed = 0

    def admit(self, item: T, *, now_s: float, link_ok: bool) -> None:
        """Drop `item` (link down or a lost packet) or queue it for delivery."""
        faults = self._faults
        if not link_ok or (faults.packet_loss > 0.0 and self._rng.random() < faults.packet_loss):
            self.dropped += 1
            return
        heapq.heappush(self._queue, (now_s + float(faults.latency_s), next(self._order), item))

    def due(self, *, now_s: float, link_ok: bool) -> list[T]:
        """Items whose delivery time has passed; items in flight are lost when the link is down."""
        out: list[T] = []
        while self._queue and self._queue[0][0] <= now_s:
            _, _, item = heapq.heappop(self._queue)
            if link_ok:
                self.passed += 1
                out.append(item)
            else:
                self.dropped += 1
        return out

    def next_due_s(self) -> float | None:
        """Wall time of the next queued item, if any."""
        return self._queue[0][0] if self._queue else None
