"""Team flights: one request flies a team plan on several registered vehicles, one flight each.

A team plan is what a plan job makes of a mission with a ``team`` (the team plan file: every
vehicle's plan and the separation certificate). :func:`start_team_flight` checks everything before
anything flies: the plan certified feasible, every team vehicle given exactly one registered
vehicle and each vehicle once, each vehicle free, each vehicle's plan within its endurance and
its certificate recomputed; then every vehicle is prepared in its own process (its limits read and
checked, raised when asked: :meth:`Fleet.prepare`), and only when every one is ready are the
flights started, so a refusal starts none and changes nothing on any vehicle. The members then
pass the team's start barrier (:class:`StartGate`): they depart one at a time, each taking off and
flying to its start only when the one before it is there, on a way certified to keep
``separation_m`` from every teammate hovering (:func:`departure_order`); each then waits at its
start until all are at theirs, and one instant starts every member's plan clock.

Each member flight is an ordinary flight of its own vehicle process (``flights.team_flight_id``
and ``team_member``): hold, resume, abort and RTL act on one member through ``/flights/{id}`` and
on every member through ``/team-flights/{id}`` (:func:`command_team`). A member whose vehicle's
link is lost fails at once (``link_lost:``), its vehicle process stops streaming and commands the
flight's policy (hold or RTL) when the link returns; the other members fly on. The team flight's
state is read from its members' rows, never stored twice (:func:`team_out`).
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from gcs.api.errors import Conflict, InvalidInput, NotFound, ServiceError
from gcs.api.fleet import replan_fly
from gcs.api.fleet.core import ActiveFlight, Fleet, PreparedFlight
from gcs.api.records import API, member_plan, plan_or_404, plan_or_409, utc
from gcs.api.schemas import (
    TeamCommandOut,
    TeamCommandResult,
    TeamFlightIn,
    TeamFlightOut,
    TeamFlightStatus,
    TeamMemberOut,
)
from gcs.db.engine import ACTIVE_FLIGHT_STATES
from gcs.db.models import Flight, Mission, Plan, TeamFlight, Vehicle
from gcs.link import TimeWarp
from planner import (
    PlanFile,
    TeamPlanFile,
    endurance_refusal,
    is_team_plan,
    parse_mission,
    recheck_plan,
)

log = logging.getLogger(__name__)

LINK_LOST = ("link_lost:", "heartbeat_lost:")  # how a flight's message starts when its vehicle's link was lost
GATE_TIMEOUT_S = 600.0  # wall seconds the members at their starts wait for the others
GATE_POLL_S = 0.02
GATE_ENDED = ("opened", "no member", "failed", "ended")  # how the start gate's last word starts once it has done its work
# wall seconds between the gate choosing the team's start instant and the instant: the requests to
# every vehicle process must arrive before it (a loaded 2-core machine: tens of ms, rarely more)
GATE_LEAD_S = 0.5


def team_plan_to_fly(session: Session, *, mission_id: int, plan_id: int | None) -> tuple[Plan, TeamPlanFile]:
    """The team plan a team flight of ``mission_id`` flies: ``plan_id`` or the mission's current plan.

    422 for a plan of another mission; 409 for a mission without a plan, a plan that is not a team
    plan, or a team plan that is not certified feasible (the message gives the certificate's reasons)."""
    plan = plan_or_409(session, mission_id) if plan_id is None else plan_or_404(session, plan_id)
    if plan.mission_id != mission_id:
        raise InvalidInput(f"plan {plan.id} belongs to mission {plan.mission_id}, not mission {mission_id}",
                           errors=[{"field": "body.plan_id", "reason": f"not a plan of mission {mission_id}"}])
    if not is_team_plan(plan.body):
        raise Conflict(f"plan {plan.id} of mission {mission_id} is a single-vehicle plan: fly it with "
                       f"POST {API}/flights")
    if plan.origin == "replan":
        raise Conflict(f"plan {plan.id} is a team member's replan (the rest of the team plan from the time it was "
                       "asked): it is certified and stored, not flown; fly the mission's team plan")
    team = TeamPlanFile.model_validate(plan.body)
    if not team.feasible:
        raise Conflict(f"team plan {plan.id} of mission {mission_id} is not certified feasible: {team.message}")
    return plan, team


def _check_members(session: Session, body: TeamFlightIn, team: TeamPlanFile) -> None:
    """Every team vehicle given exactly one registered vehicle, each vehicle once (422, 404)."""
    names = [v.name for v in team.vehicles]
    errors = [{"field": f"body.vehicles.{name}", "reason": f"not a vehicle of the team {names}"}
              for name in body.vehicles if name not in names]
    errors += [{"field": "body.vehicles", "reason": f"team vehicle {name!r} has no vehicle to fly it"}
               for name in names if name not in body.vehicles]
    seen: dict[int, str] = {}
    for name, vid in body.vehicles.items():
        if vid in seen:
            errors.append({"field": f"body.vehicles.{name}",
                           "reason": f"vehicle {vid} is listed twice: for {seen[vid]!r} and {name!r}"})
        seen.setdefault(vid, name)
    if errors:
        raise InvalidInput("invalid team flight: " + "; ".join(f"{e['field']}: {e['reason']}" for e in errors),
                           errors=errors)
    for name, vid in body.vehicles.items():
        if session.get(Vehicle, vid) is None:
            raise NotFound(f"no vehicle with id {vid} (given for team vehicle {name!r})")


def _check_plans(plan: Plan, team: TeamPlanFile) -> dict[str, Plan]:
    """Each member's plan as a plan of its own, its endurance and recomputed certificate checked (409)."""
    mission = parse_mission(plan.planned_mission)
    out = {}
    for i, member in enumerate(team.vehicles):
        planned, own = mission.member(i), PlanFile.model_validate(member.plan.model_dump(mode="json"))
        short = endurance_refusal(planned, own)
        if short is not None:
            raise Conflict(f"team vehicle {member.name!r} of plan {plan.id}: its plan does not fit the vehicle's "
                           f"endurance: {short}")
        check = recheck_plan(planned, own)
        if check.differences:
            raise Conflict(f"team vehicle {member.name!r} of plan {plan.id}: its plan does not hold what its "
                           f"certificate claims: {'; '.join(check.differences)}")
        out[member.name] = member_plan(plan, member.name)
    return out


@dataclasses.dataclass(frozen=True)
class Departures:
    """The order a team's members depart in, and what each must keep clear of on its way.

    ``order`` names the members; ``starts`` and ``positions`` are their plans' starts and where they
    are now (mission frame), ``airborne`` those already flying (taken over where they hover)."""

    order: tuple[str, ...]
    starts: dict[str, tuple[float, float]]
    positions: dict[str, tuple[float, float]]
    airborne: frozenset[str]
    separation_m: float

    def keep_clear(self, name: str, departed: list[str]) -> list[tuple[float, float, float]]:
        """What ``name``'s way to its start keeps ``separation_m`` from: the starts of ``departed`` (they
        hover there) and where the members still to depart hover, if airborne (on the ground they are
        below the flight altitude, and take off only once ``name`` is at its start)."""
        later = [n for n in self.order[self.order.index(name) + 1:] if n in self.airborne]
        return ([(*self.starts[n], self.separation_m) for n in departed]
                + [(*self.positions[n], self.separation_m) for n in later])


def departure_order(names: list[str], starts: dict[str, tuple[float, float]],
                    positions: dict[str, tuple[float, float]], airborne: frozenset[str],
                    separation_m: float) -> tuple[Departures | None, str]:
    """The order the members depart in (the team's, else the first other that works), or None and why not.

    Members depart one at a time: each takes off (climbs where it is, or is taken over where it
    hovers) and flies to its start while those before it hover at their starts and those after it
    wait where they are. An order works when every member's take-off point is ``separation_m`` from
    the starts of those before it, and its start is ``separation_m`` from where each airborne member
    after it hovers; its transit then keeps those distances by its certificate (the plan's starts are
    certified apart by the team certificate)."""

    def conflict(order: tuple[str, ...]) -> str | None:
        for k, name in enumerate(order):
            for before in order[:k]:
                gap = math.dist(positions[name], starts[before])
                if gap < separation_m:
                    return (f"{name} would take off {gap:.1f} m from {before}'s start, where {before} "
                            f"hovers by then (separation_m {separation_m:g})")
            for after in order[k + 1:]:
                gap = math.dist(starts[name], positions[after])
                if after in airborne and gap < separation_m:
                    return (f"{name}'s start is {gap:.1f} m from where {after} hovers "
                            f"(separation_m {separation_m:g})")
        return None

    first = conflict(tuple(names))
    if first is None:
        return Departures(tuple(names), starts, positions, airborne, separation_m), ""
    for order in itertools.permutations(names):  # at most a few vehicles: a few dozen orders
        if conflict(order) is None:
            return Departures(order, starts, positions, airborne, separation_m), ""
    return None, f"no order of departures keeps the team apart on the way to its starts: {first}"


def _starts(team: TeamPlanFile, plans: dict[str, Plan]) -> dict[str, tuple[float, float]]:
    """Each member's plan start (mission frame)."""
    out = {}
    for v in team.vehicles:
        x, y = PlanFile.model_validate(plans[v.name].body).trajectory().position(np.array([0.0]))[0]
        out[v.name] = (float(x), float(y))
    return out


def _named(name: str, vid: int, exc: ServiceError) -> ServiceError:
    """``exc`` again, its message starting with the team vehicle it is about."""
    again = type(exc)(f"team vehicle {name!r} (vehicle {vid}): {exc.message}", errors=exc.errors)
    return again


def start_team_flight(sessions: sessionmaker[Session], fleet: Fleet, body: TeamFlightIn, *,
                      adaptive: dict[str, Any] | None = None) -> TeamFlight:
    """Fly the team plan: every check, then every vehicle prepared, then every flight started
    (module docstring). A refusal (404, 409, 422, 503) names the team vehicle and starts nothing.
    ``adaptive`` (the members' replanner request, the map included) makes every member an adaptive
    flight whose replans the team certifies (:class:`gcs.adaptive.team.TeamSplices`)."""
    with sessions() as session:
        if session.get(Mission, body.mission_id) is None:
            raise NotFound(f"no mission with id {body.mission_id}")
        plan, team = team_plan_to_fly(session, mission_id=body.mission_id, plan_id=body.plan_id)
        _check_members(session, body, team)
        session.expunge(plan)
    plans = _check_plans(plan, team)
    for name, vid in body.vehicles.items():  # the cheap refusals before any vehicle is asked anything
        try:
            fleet.process(vid)
            active = fleet.active(vid)
        except ServiceError as exc:
            raise _named(name, vid, exc) from None
        if active is not None:
            raise Conflict(f"team vehicle {name!r} (vehicle {vid}) is flying mission {active.mission_id} "
                           f"(flight {active.flight_id}): one flight per vehicle; hold or abort it first")
    order = [v.name for v in team.vehicles]
    # the members' plans played on one clock: the team's common ramps from and to rest (gcs.link.playback)
    ramps = TimeWarp.common_ramps([PlanFile.model_validate(plans[n].body).trajectory() for n in order])

    splices = None
    if adaptive is not None:
        from gcs.adaptive import TeamSplices

        splices = TeamSplices(team, {n: parse_mission(plans[n].planned_mission) for n in order})

    def prepare(name: str) -> PreparedFlight:
        vid = body.vehicles[name]
        own = None if adaptive is None or splices is None else \
            {**adaptive, "map": splices.search_map(name, adaptive["map"], at_s=0.0)}
        try:
            return fleet.prepare(mission_id=body.mission_id, vehicle_id=vid, plan=plans[name],
                                 time_scale=body.time_scale, policy=body.policy,
                                 set_vehicle_limits=body.set_vehicle_limits, adaptive=own,
                                 message=f"starting: team flight vehicle {name!r}"
                                         + (", adaptive" if adaptive is not None else ""))
        except ServiceError as exc:
            raise _named(name, vid, exc) from None

    prepared, refusal = _all(prepare, order)
    if refusal is not None:
        for p in prepared.values():
            fleet.cancel(p)
        raise refusal
    try:  # whatever goes wrong from here, no prepared vehicle stays reserved with its limits raised
        with sessions.begin() as session:
            row = TeamFlight(mission_id=body.mission_id, plan_id=plan.id, members=dict(body.vehicles),
                             policy=body.policy, time_scale=next(iter(prepared.values())).time_scale,
                             message=f"{len(order)} vehicles: " + ", ".join(f"{n} on vehicle {body.vehicles[n]}"
                                                                          for n in order))
            session.add(row)
            session.flush()
            session.expunge(row)
    except BaseException:
        for p in prepared.values():
            fleet.cancel(p)
        raise
    if splices is not None:
        fleet.team_splices[row.id] = splices
    started: list[Flight] = []
    for name in order:
        try:
            started.append(fleet.launch(dataclasses.replace(prepared.pop(name), team=(row.id, name),
                                                            team_start={"ramps_s": list(ramps), "depart": True})))
        except BaseException as exc:
            for p in prepared.values():
                fleet.cancel(p)
            for flight in started:
                try:
                    fleet.command(flight.id, "abort")
                except ServiceError:
                    pass  # it ended meanwhile
            if not isinstance(exc, ServiceError):
                raise
            raise Conflict(f"team flight {row.id}: team vehicle {name!r} (vehicle {body.vehicles[name]}) did not "
                           f"start: {exc.message}; the members started before it were aborted") from None
    gate = StartGate(sessions, fleet, row.id, {f.team_member or "": (f.vehicle_id, f.id) for f in started},
                     starts=_starts(team, plans), separation_m=team.certificate.separation_m)
    gate.begin()
    return row


class StartGate(threading.Thread):
    """The team's start barrier: the separation certificate holds for plans flown on one clock.

    With ``departures`` the members first depart one at a time, in its order: each waits on the
    ground (phase ``depart_wait``) until the one before it is at its start, then takes off and flies
    to its start on a way certified to keep ``separation_m`` from the teammates hovering
    (:meth:`Departures.keep_clear`, :meth:`Fleet.depart`); a member that ends on its way is left out
    and the next departs. Each member's flight flies to its start at its own pace (an ArduCopter's
    take-off and transits of different lengths take different times) and waits there, nearly stopped,
    streaming its start setpoint in the setpoint mode (phase ``at_start``: it is ready;
    :class:`gcs.flight.FlightOptions` ``team_start``). When every member still flying is ready,
    the gate chooses one instant ``GATE_LEAD_S`` ahead (``time.time()``, which every process on
    the machine shares) and sends it to every member's vehicle process at once
    (:meth:`Fleet.start_plan`); each starts its plan clock at that instant, not when the message
    arrives, and plays its plan with the team's common ramps, so one instant gives every member
    the same plan time. The same flight flies on: no hold, no hand-over. A member that ends
    before it is ready (a lost link) is left out and the others go on; after ``GATE_TIMEOUT_S``
    the gate starts those ready and holds the others where they are.
    """

    def __init__(self, sessions: sessionmaker[Session], fleet: Fleet, team_flight_id: int,
                 members: dict[str, tuple[int, int]], *, starts: dict[str, tuple[float, float]] | None = None,
                 separation_m: float = 0.0) -> None:
        super().__init__(name=f"team-{team_flight_id}-gate", daemon=True)
        self._sessions = sessions
        self._fleet = fleet
        self._team = team_flight_id
        self._members = members
        self._starts = starts  # with them, the members depart one at a time (the flights wait for their turn)
        self._separation_m = separation_m

    def _say(self, text: str) -> None:
        with self._sessions.begin() as session:
            row = session.get(TeamFlight, self._team)
            if row is not None:
                row.message = f"{row.message.split('; start gate:')[0]}; start gate: {text}"

    def begin(self) -> None:
        """Say that the gate waits (before the caller answers: the team flight shows it at once), then run."""
        if self._starts is not None:
            self._say("members depart one at a time (" + ", ".join(self._members)
                      + " unless another order keeps them apart), each once the one before it is at its start, "
                      "and wait there until all are at theirs")
        else:
            self._say("every member flies to its start and waits there until all are at theirs")
        self.start()

    def run(self) -> None:
        try:
            self._run()
        except Exception as exc:  # noqa: BLE001 - a gate that fails says so; the members keep their flights
            log.exception("team flight %s: start gate failed", self._team)
            self._say(f"failed ({type(exc).__name__}: {exc}); members not started wait at their starts "
                      f"(abort or hold the team flight)")

    def _at_start(self, vid: int, fid: int) -> ActiveFlight | None:
        active = self._fleet.active(vid)
        return active if active is not None and active.flight_id == fid else None

    def _depart_in_turn(self, deadline: float, ready: dict[str, int], dropped: list[str]) -> dict[str, tuple[int, int]]:
        """The departures, one member at a time (class docstring). Every member first finishes its
        preflight and waits on the ground for its turn (its telemetry is flowing by then: where it is
        decides the order, :func:`departure_order`). Returns the members still to reach their starts when
        the deadline comes (the gate holds them); the others end in ``ready`` or ``dropped``."""
        assert self._starts is not None
        waiting: dict[str, tuple[float, float]] = {}
        airborne: set[str] = set()
        for name, (vid, fid) in self._members.items():
            while True:
                active = self._at_start(vid, fid)
                if active is None:
                    dropped.append(f"{name} ({self._ended(fid)})")
                    break
                if active.progress.get("phase") == "depart_wait":
                    state = self._fleet.state(vid)
                    if state.position_m is not None:
                        waiting[name] = (float(state.position_m[0]), float(state.position_m[1]))
                        if state.armed:
                            airborne.add(name)
                        break
                if time.monotonic() > deadline:  # those not ended are held by the gate
                    return {n: m for n, m in self._members.items() if self._at_start(*m) is not None}
                time.sleep(GATE_POLL_S)
        departures, why = departure_order(list(waiting), {n: self._starts[n] for n in waiting}, waiting,
                                          frozenset(airborne), self._separation_m)
        if departures is None:  # none flies: each is held where it is (on the ground, or hovering)
            for name in waiting:
                self._hold(name, f"held where it is: {why}", dropped)
            return {}
        departed: list[str] = []
        for k, name in enumerate(departures.order):
            vid, fid = self._members[name]
            if self._at_start(vid, fid) is None:
                dropped.append(f"{name} ({self._ended(fid)})")
                continue
            try:
                self._fleet.depart(fid, keep_clear=departures.keep_clear(name, departed))
            except ServiceError as exc:  # left where it is: its flight ends there, never on its own
                self._hold(name, f"did not depart: {exc.message}", dropped)
                continue
            self._say(f"{name} departs ({k + 1} of {len(departures.order)})"
                      + (f"; {', '.join(ready)} at their starts" if ready else ""))
            while time.monotonic() < deadline:
                active = self._at_start(vid, fid)
                if active is None:
                    dropped.append(f"{name} ({self._ended(fid)})")
                    break
                if active.progress.get("phase") == "at_start":
                    ready[name] = fid
                    departed.append(name)
                    break
                time.sleep(GATE_POLL_S)
            else:
                return {n: self._members[n] for n in departures.order[k:]}
        return {}

    def _hold(self, name: str, why: str, dropped: list[str]) -> None:
        dropped.append(f"{name} ({why})")
        try:
            self._fleet.command(self._members[name][1], "hold")
        except ServiceError:
            pass  # it ended meanwhile

    def _run(self) -> None:
        ready: dict[str, int] = {}
        dropped: list[str] = []
        deadline = time.monotonic() + GATE_TIMEOUT_S
        said: list[str] = []
        pending = (self._depart_in_turn(deadline, ready, dropped) if self._starts is not None
                   else dict(self._members))
        while pending and time.monotonic() < deadline:
            for name, (vid, fid) in list(pending.items()):
                active = self._at_start(vid, fid)
                if active is None:  # ended before its start: left out
                    dropped.append(f"{name} ({self._ended(fid)})")
                    del pending[name]
                elif active.progress.get("phase") == "at_start":
                    ready[name] = fid
                    del pending[name]
            if pending and ready and list(ready) != said:
                said = list(ready)
                self._say(f"{', '.join(ready)} ready at their starts, waiting for {', '.join(pending)}")
            time.sleep(GATE_POLL_S)
        for name, (_vid, fid) in pending.items():  # not at its start in time: held where it is, never on its own clock
            try:
                self._fleet.command(fid, "hold")
                dropped.append(f"{name} (not at its start within {GATE_TIMEOUT_S:.0f} s: held)")
            except ServiceError as exc:
                dropped.append(f"{name} (not at its start within {GATE_TIMEOUT_S:.0f} s; hold: {exc.message})")
        for name, fid in list(ready.items()):  # a member may have ended while it waited
            if self._at_start(self._members[name][0], fid) is None:
                dropped.append(f"{name} ({self._ended(fid)})")
                del ready[name]
        if not ready:
            self._say("no member reached its start: " + ", ".join(dropped))
            return
        at = time.time() + GATE_LEAD_S
        with ThreadPoolExecutor(max_workers=len(ready), thread_name_prefix=f"team-{self._team}-go") as pool:
            outcome = dict(zip(ready, pool.map(lambda n: self._start(ready[n], at), ready), strict=True))
        started = {n: lead for n, (lead, _) in outcome.items() if lead is not None}
        failed = [f"{n}: {why}" for n, (lead, why) in outcome.items() if lead is None]
        stamp = datetime.fromtimestamp(at, tz=UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")
        leads = f"{min(started.values()):.2f}-{max(started.values()):.2f} s" if started else "-"
        self._say(f"opened: {', '.join(started) or 'nobody'} started their plans on one clock at {stamp} "
                  f"(the instant reached their vehicle processes {leads} ahead of it)"
                  + (f"; not started: {'; '.join(failed)}" if failed else "")
                  + (f"; {', '.join(dropped)} did not reach their starts" if dropped else ""))

    def _ended(self, flight_id: int) -> str:
        with self._sessions() as session:
            row = session.get(Flight, flight_id)
            return "gone" if row is None else f"flight {flight_id} {row.status}: {row.message}"

    def _start(self, flight_id: int, at_unix_s: float) -> tuple[float | None, str]:
        """Start the member's plan clock at the team's instant: (the lead it came with, "") or (None, why not)."""
        try:
            return self._fleet.start_plan(flight_id, at_unix_s=at_unix_s), ""
        except ServiceError as exc:
            return None, exc.message


def _all(prepare: Callable[[str], PreparedFlight], order: list[str]
         ) -> tuple[dict[str, PreparedFlight], BaseException | None]:
    """Prepare every member at once (each waits on its own vehicle); the prepared ones and the first
    refusal (a :class:`ServiceError`, or anything else that went wrong: the caller cancels the
    prepared ones before raising it)."""
    with ThreadPoolExecutor(max_workers=len(order), thread_name_prefix="team-prepare") as pool:
        futures = {name: pool.submit(prepare, name) for name in order}
    done: dict[str, PreparedFlight] = {}
    refusal: BaseException | None = None
    for name in order:
        exc = futures[name].exception()
        if exc is None:
            done[name] = futures[name].result()
        elif refusal is None:  # the first in team order
            refusal = exc
    return done, refusal


# reading a team flight ---------------------------------------------------------------------


def _members(session: Session, row: TeamFlight) -> list[tuple[str, int, list[Flight]]]:
    flights = session.scalars(select(Flight).where(Flight.team_flight_id == row.id).order_by(Flight.id)).all()
    return [(name, int(vid), [f for f in flights if f.team_member == name]) for name, vid in row.members.items()]


def _member_out(name: str, vid: int, flights: list[Flight]) -> TeamMemberOut:
    current = flights[-1] if flights else None
    lost = current is not None and current.status == "failed" and current.message.startswith(LINK_LOST)
    return TeamMemberOut(name=name, vehicle_id=vid, flight_id=current.id if current else None,
                         flights=[f.id for f in flights], status=current.status if current else None,
                         message=current.message if current else "no flight", progress=current.progress if current
                         else 0.0, link_lost=lost)


def _resume_together(sessions: sessionmaker[Session], fleet: Fleet, row: TeamFlight, members: list[TeamMemberOut], *,
                     time_scale: float | None, set_vehicle_limits: bool) -> list[TeamCommandResult]:
    """Resume every held member on one clock: each flies the rest of its plan from where it was held
    (a new flight taking its vehicle over in the air, no transit: it is there), through the start
    barrier (:class:`StartGate`) as at the team's start, so one instant starts every member's clock
    again. The clocks are then as far apart as the members' held plan times (one hold command for
    all: the plan time each had flown when it stopped), which their reported plan clocks include."""
    out: dict[str, TeamCommandResult] = {}
    args: dict[str, dict[str, Any]] = {}
    for m in members:
        if m.status != "held" or m.flight_id is None:
            out[m.name] = TeamCommandResult(name=m.name, vehicle_id=m.vehicle_id, flight_id=m.flight_id, done=False,
                                            message=f"flight {m.flight_id} is {m.status}: nothing to resume")
            continue
        try:
            args[m.name] = replan_fly.resume_args(sessions, m.flight_id)
        except ServiceError as exc:
            out[m.name] = TeamCommandResult(name=m.name, vehicle_id=m.vehicle_id, flight_id=m.flight_id, done=False,
                                            message=exc.message)
    rests = {n: PlanFile.model_validate(a["plan_body"]) for n, a in args.items()}
    ramps = TimeWarp.common_ramps([r.trajectory() for r in rests.values()]) if rests else (0.0, 0.0)
    held_at = {n: float(a["plan_offset_s"]) for n, a in args.items()}
    apart = max(held_at.values(), default=0.0) - min(held_at.values(), default=0.0)
    by_name = {m.name: m for m in members}

    def start(name: str) -> tuple[str, Flight | ServiceError]:
        a, m = args[name], by_name[name]
        try:
            prepared = fleet.prepare(
                mission_id=a["mission_id"], vehicle_id=a["vehicle_id"], plan=a["plan"],
                time_scale=time_scale if time_scale is not None else a["time_scale"], policy=row.policy,
                airborne_handover=True, set_vehicle_limits=set_vehicle_limits, plan_body=a["plan_body"],
                plan_offset_s=held_at[name], team=(row.id, name),
                message=f"starting: resumes flight {m.flight_id} from plan time {held_at[name]:.2f} s on the "
                        f"team's clock (the held members' plan times {apart:.2f} s apart)")
            return name, fleet.launch(dataclasses.replace(prepared, team_start={"ramps_s": list(ramps)}))
        except ServiceError as exc:
            return name, exc

    started: dict[str, tuple[int, int]] = {}
    if args:
        with ThreadPoolExecutor(max_workers=len(args), thread_name_prefix=f"team-{row.id}-resume") as pool:
            for name, got in pool.map(start, list(args)):
                m = by_name[name]
                if isinstance(got, ServiceError):
                    out[name] = TeamCommandResult(name=name, vehicle_id=m.vehicle_id, flight_id=m.flight_id,
                                                  done=False, message=got.message)
                else:
                    out[name] = TeamCommandResult(name=name, vehicle_id=m.vehicle_id, flight_id=got.id, done=True,
                                                  message=got.message)
                    started[name] = (got.vehicle_id, got.id)
    if started:
        StartGate(sessions, fleet, row.id, started).begin()
    return [out[m.name] for m in members]


def _who(m: TeamMemberOut) -> str:
    return f"{m.name} (vehicle {m.vehicle_id}, flight {m.flight_id})"


def clock_spread_s(members: list[TeamMemberOut], live: list[dict[str, Any]], *, time_scale: float) -> float | None:
    """How far apart the members' plan clocks are now (plan seconds), from the vehicle processes'
    progress ``live`` (:meth:`Fleet.snapshot`): each member's plan clock (``plan_clock_s``, plan
    seconds since its plan started, before the ramps; its plan time where it has none) carried to
    one instant (the newest report's ``time_unix_s``) at ``time_scale`` plan seconds per second, so
    reports read at different instants are compared at one; None unless two or more fly their plans."""
    current = {m.flight_id for m in members}
    flying = [f for f in live if f["flight_id"] in current and f.get("phase") == "plan"]
    if len(flying) < 2:
        return None
    clocked = all(f.get("plan_clock_s") is not None for f in flying)
    stamps = [f.get("time_unix_s") for f in flying]
    ref = max((float(t) for t in stamps if t is not None), default=0.0)
    times = [float(f["plan_clock_s"] if clocked else f["plan_time_s"])
             + (0.0 if t is None else (ref - float(t)) * time_scale) for f, t in zip(flying, stamps, strict=True)]
    return round(max(times) - min(times), 3)


def team_out(session: Session, row: TeamFlight, live: list[dict[str, Any]] | None = None) -> TeamFlightOut:
    """The team flight with its members' state; its status and message from theirs (module docstring).
    ``live``: the fleet's progress snapshot, for ``plan_clock_spread_s``."""
    members = [_member_out(*m) for m in _members(session, row)]
    statuses = [m.status for m in members]
    failed = [m for m in members if m.status in ("failed", "interrupted")]
    lost = [m for m in members if m.link_lost]
    notes = [f"{_who(m)} lost its link ({m.message}): setpoints stopped, its policy ({row.policy}) is "
             "commanded when the link returns" for m in lost]
    notes += [f"{_who(m)} {m.status}: {m.message}" for m in failed if m not in lost]
    ok = [m.name for m in members if m.status == "succeeded"]
    gate = row.message.split("; start gate: ", 1)[1] if "; start gate: " in row.message else ""
    active = any(s in ACTIVE_FLIGHT_STATES for s in statuses)
    if gate and not gate.startswith(GATE_ENDED) and not active:
        # the gate's thread is gone with its members (a service restart interrupted them all): it waits no more
        gate = f"ended with its members, none active now (it said: {gate})"
    status: TeamFlightStatus
    if gate and not gate.startswith(GATE_ENDED) and active:  # members depart, or wait at their starts
        status = "flying"
        message = f"starting: {gate}; " + ", ".join(f"{m.name} {m.status}" for m in members)
        message += "".join(f"; {n}" for n in notes)
    elif active:
        status = "flying"
        flying = ", ".join(f"{m.name} {m.status}" for m in members if m.status in ACTIVE_FLIGHT_STATES)
        message = f"flying: {flying}" + "".join(f"; {n}" for n in notes) + ("; the others fly on" if notes else "")
    elif all(s == "succeeded" for s in statuses):
        status, message = "completed", "completed: every vehicle flew its plan"
    elif failed:
        status = "failed"
        message = "failed: " + "; ".join(notes) + (f"; {', '.join(ok)} succeeded" if ok else "")
    elif any(s == "aborted" for s in statuses):
        status = "aborted"
        message = "aborted: " + ", ".join(f"{m.name} {m.status}" for m in members)
    else:
        status = "held"
        message = ("held: " + ", ".join(m.name for m in members if m.status == "held")
                   + f" held (POST {API}/team-flights/{row.id}/resume flies the rest)"
                   + (f"; {', '.join(ok)} succeeded" if ok else ""))
    return TeamFlightOut(
        id=row.id, mission_id=row.mission_id, plan_id=row.plan_id, status=status, message=message,
        policy="rtl" if row.policy == "rtl" else "hold", time_scale=row.time_scale, members=members,
        failed=[m.name for m in failed], link_lost=[m.name for m in lost], created_at=utc(row.created_at),
        start_gate=gate,
        plan_clock_spread_s=None if live is None else clock_spread_s(members, live, time_scale=row.time_scale),
        links={"self": f"{API}/team-flights/{row.id}", "plan": f"{API}/plans/{row.plan_id}",
               "mission": f"{API}/missions/{row.mission_id}", "map": f"{API}/missions/{row.mission_id}/map"},
    )


def team_or_404(session: Session, team_flight_id: int) -> TeamFlight:
    row = session.get(TeamFlight, team_flight_id)
    if row is None:
        raise NotFound(f"no team flight with id {team_flight_id}")
    return row


# commands on every member --------------------------------------------------------------------


def command_team(sessions: sessionmaker[Session], fleet: Fleet, team_flight_id: int, action: str, *,
                 time_scale: float | None = None, set_vehicle_limits: bool = False) -> TeamCommandOut:
    """``hold``, ``abort``, ``rtl`` or ``resume`` every member it applies to, all at once; 409 when it
    applies to none (the message says why for each). ``hold`` and ``abort`` take the active members,
    ``resume`` the held ones (one new flight each, in the air, all from one plan time through the start
    barrier: :func:`_resume_together`), ``rtl`` the active ones (aborted, then
    RTL) and those whose vehicle is still in the air after its flight ended."""
    with sessions() as session:
        row = team_or_404(session, team_flight_id)
        members = [_member_out(*m) for m in _members(session, row)]
    if action == "resume":
        results = _resume_together(sessions, fleet, row, members, time_scale=time_scale,
                                   set_vehicle_limits=set_vehicle_limits)
        return _answer(sessions, fleet, team_flight_id, action, results)

    def act(m: TeamMemberOut) -> TeamCommandResult:
        def result(done: bool, message: str, flight_id: int | None = m.flight_id) -> TeamCommandResult:
            return TeamCommandResult(name=m.name, vehicle_id=m.vehicle_id, flight_id=flight_id, done=done,
                                     message=message)
        active = m.status in ACTIVE_FLIGHT_STATES and m.flight_id is not None
        try:
            if action in ("hold", "abort"):
                if not active:
                    return result(False, f"flight {m.flight_id} is {m.status}: nothing to {action}")
                return result(True, fleet.command(int(m.flight_id), action).message)  # type: ignore[arg-type]
            if active:
                return result(True, fleet.rtl(int(m.flight_id), time_scale=time_scale).message)  # type: ignore[arg-type]
            if not fleet.state(m.vehicle_id).armed:
                return result(False, f"flight {m.flight_id} is {m.status} and the vehicle is not armed: no RTL")
            scale = time_scale if time_scale is not None else row.time_scale
            out = fleet.command_vehicle(m.vehicle_id, "rtl", altitude_m=None, wait_landed=False, time_scale=scale)
            return result(True, out.message)
        except ServiceError as exc:
            return result(False, exc.message)

    with ThreadPoolExecutor(max_workers=len(members), thread_name_prefix=f"team-{action}") as pool:
        results = list(pool.map(act, members))
    return _answer(sessions, fleet, team_flight_id, action, results)


def _answer(sessions: sessionmaker[Session], fleet: Fleet, team_flight_id: int, action: str,
            results: list[TeamCommandResult]) -> TeamCommandOut:
    """The command's answer: 409 when it applied to no member, else what it did and the team flight."""
    if not any(r.done for r in results):
        raise Conflict(f"team flight {team_flight_id}: {action} applies to no member: "
                       + "; ".join(f"{r.name}: {r.message}" for r in results))
    with sessions() as session:
        out = team_out(session, team_or_404(session, team_flight_id), fleet.snapshot())
    return TeamCommandOut(action=action, results=results, team_flight=out)  # type: ignore[arg-type]


__all__ = ["command_team", "start_team_flight", "team_or_404", "team_out", "team_plan_to_fly"]
