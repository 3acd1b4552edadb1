"""A team's departures: members take off and fly to their starts one at a time, each way kept
``separation_m`` from the teammates already hovering (``gcs.api.teams.departure_order``). The
flights themselves: tests/service/test_team_flights.py (fakes) and test_team_flight_sitl.py."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.api.teams import departure_order
from gcs.flight import Flight, FlightOptions
from gcs.link import VehicleLink, open_transport
from planner import Trajectory

SEP = 10.0
STARTS = {"alpha": (5.0, 70.0), "bravo": (5.0, 100.0), "charlie": (5.0, 130.0)}


def test_the_teams_order_is_kept_when_it_works_and_each_way_keeps_clear_of_those_before_it() -> None:
    at_home = {n: (0.0, 0.0) for n in STARTS}  # one launch point, on the ground
    deps, why = departure_order(list(STARTS), STARTS, at_home, frozenset(), SEP)
    assert deps is not None and why == ""
    assert deps.order == ("alpha", "bravo", "charlie")
    assert deps.keep_clear("alpha", []) == []
    assert deps.keep_clear("charlie", ["alpha", "bravo"]) == [(5.0, 70.0, SEP), (5.0, 100.0, SEP)]


def test_another_order_when_a_take_off_point_is_beside_an_earlier_members_start() -> None:
    # bravo stands 4 m from alpha's start: it must climb before alpha hovers there
    positions = {"alpha": (0.0, 0.0), "bravo": (5.0, 74.0), "charlie": (0.0, 0.0)}
    deps, _ = departure_order(list(STARTS), STARTS, positions, frozenset(), SEP)
    assert deps is not None and deps.order.index("bravo") < deps.order.index("alpha")


def test_airborne_members_still_to_depart_are_kept_clear_of_where_they_hover() -> None:
    positions = {"alpha": (0.0, 0.0), "bravo": (40.0, 40.0), "charlie": (0.0, 0.0)}
    deps, _ = departure_order(list(STARTS), STARTS, positions, frozenset({"bravo"}), SEP)
    assert deps is not None and deps.order == ("alpha", "bravo", "charlie")
    assert deps.keep_clear("alpha", []) == [(40.0, 40.0, SEP)]  # bravo hovers there until its turn
    assert deps.keep_clear("charlie", ["alpha", "bravo"]) == [(5.0, 70.0, SEP), (5.0, 100.0, SEP)]


def test_no_order_is_refused_naming_the_pair() -> None:
    # each stands beside the other's start: whoever goes first hovers beside the other's take-off
    starts = {"alpha": (0.0, 0.0), "bravo": (50.0, 0.0)}
    positions = {"alpha": (48.0, 0.0), "bravo": (2.0, 0.0)}
    deps, why = departure_order(list(starts), starts, positions, frozenset(), SEP)
    assert deps is None
    assert "no order of departures" in why and "bravo would take off 2.0 m from alpha's start" in why


@pytest.mark.parametrize("row", [(1.0, 2.0, 0.0), (1.0, float("nan"), 5.0)])
def test_a_flight_refuses_a_bad_keep_clear_and_departs_only_when_waiting_for_its_turn(row, make_fake) -> None:
    fake = make_fake("px4")
    link = VehicleLink(open_transport(f"udpout:127.0.0.1:{fake.address[1]}"))
    try:
        traj = Trajectory(np.array([[0.0, 0.0], [10.0, 0.0]]), 5.0)
        flight = Flight(link, traj, FlightOptions(altitude_m=10.0, team_depart=True))
        with pytest.raises(ValueError, match="keep_clear"):
            flight.depart([row])
        assert flight.depart([(1.0, 2.0, 3.0)]) is False  # not running: not waiting for its turn
    finally:
        link.close()
