"""Live probability maps, one per mission, persisted as snapshots after every scan.

The map of a mission is loaded from its latest snapshot (or built from the
mission's prior) on first use and kept in memory. A scan is applied to a *copy*
under the mission's lock; the scan row and the new snapshot are committed in one
transaction; only then does the copy replace the live map. A bad scan (a
detection outside the grid, a time going backwards) changes nothing.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from estimator.errors import EstimatorError
from estimator.map import Peak, ProbabilityMap
from gcs.api.errors import InvalidInput, NotFound
from gcs.db.models import MapSnapshot, Mission, Scan
from gcs.scan_body import to_scan
from planner import Mission as MissionModel
from planner import mission_map, parse_mission


@dataclass
class LiveMap:
    mission: MissionModel
    pmap: ProbabilityMap
    scans: int
    last_scan_time_s: float | None


@dataclass(frozen=True)
class Ingested:
    scan_id: int
    peak: Peak
    cells_in_view: int
    detections_used: int
    values: np.ndarray  # the map after this scan, flat (n * n,): what an adaptive flight is sent


class MapStore:
    """The missions' maps; thread-safe (one lock per mission)."""

    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self._sessions = sessions
        self._maps: dict[int, LiveMap] = {}
        self._locks: dict[int, threading.Lock] = {}
        self._guard = threading.Lock()

    def _lock(self, mission_id: int) -> threading.Lock:
        with self._guard:
            return self._locks.setdefault(mission_id, threading.Lock())

    def get(self, mission_id: int) -> LiveMap:
        """The live map of ``mission_id`` (NotFound for an unknown mission)."""
        with self._lock(mission_id):
            return self._load(mission_id)

    def peaks(self) -> dict[int, Peak]:
        """Peaks of the maps in memory (the live stream's view; no database access)."""
        with self._guard:
            maps = dict(self._maps)
        return {mid: live.pmap.peak() for mid, live in maps.items()}

    def forget(self, mission_id: int) -> None:
        with self._guard:
            self._maps.pop(mission_id, None)

    def ingest(self, mission_id: int, *, time_s: float, position_m: tuple[float, float],
               heading_deg: float, detections_m: list[tuple[float, float]]) -> Ingested:
        """Predict to ``time_s``, correct with the detections, persist; InvalidInput on a bad scan."""
        with self._lock(mission_id):
            live = self._load(mission_id)
            if live.last_scan_time_s is not None and time_s < live.last_scan_time_s:
                raise InvalidInput(
                    f"scan time_s {time_s} is before the mission's last scan at "
                    f"{live.last_scan_time_s} s: scans must come in time order"
                )
            updated = live.pmap.copy()
            try:
                scan = to_scan(time_s=time_s, position_m=position_m, heading_deg=heading_deg,
                               detections_m=detections_m)
                report = updated.assimilate(scan)
            except EstimatorError as exc:
                raise InvalidInput(f"scan rejected, map unchanged: {exc}") from None
            peak = updated.peak()
            with self._sessions.begin() as session:
                row = Scan(mission_id=mission_id, time_s=time_s, position_m=list(position_m),
                           heading_deg=heading_deg, detections_m=[list(d) for d in detections_m],
                           peak={"position_m": list(peak.position_m), "cell": peak.cell_index,
                                 "probability": peak.probability})
                session.add(row)
                session.flush()
                session.add(MapSnapshot(mission_id=mission_id, scan_id=row.id, time_s=time_s,
                                        body=updated.to_json()))
                scan_id = row.id
            live.pmap = updated
            live.scans += 1
            live.last_scan_time_s = time_s
            return Ingested(scan_id=scan_id, peak=peak, cells_in_view=report.cells_in_view,
                            detections_used=report.detections_used, values=updated.flat)

    def _load(self, mission_id: int) -> LiveMap:
        live = self._maps.get(mission_id)
        if live is not None:
            return live
        with self._sessions() as session:
            row = session.get(Mission, mission_id)
            if row is None:
                raise NotFound(f"no mission with id {mission_id}")
            mission = parse_mission(row.body)
            snap = session.scalars(
                select(MapSnapshot).where(MapSnapshot.mission_id == mission_id)
                .order_by(MapSnapshot.id.desc()).limit(1)
            ).first()
            count = session.scalar(select(func.count()).select_from(Scan).where(Scan.mission_id == mission_id))
        if snap is None:
            live = LiveMap(mission=mission, pmap=mission_map(mission), scans=0, last_scan_time_s=None)
        else:
            live = LiveMap(mission=mission, pmap=ProbabilityMap.from_json(snap.body),
                           scans=int(count or 0), last_scan_time_s=snap.time_s)
        with self._guard:
            self._maps[mission_id] = live
        return live
