"""Live probability maps, one per mission, persisted as snapshots after every scan.

The map of a mission is loaded from its latest snapshot (or built from the
mission's prior) on first use and kept in memory. A scan is applied to a *copy*
under the mission's lock; the scan row and the new snapshot are committed in one
transaction; only then does the copy replace the live map. A bad scan (a
detection outside the grid, a time going backwards) changes nothing.

With several replicas on one PostgreSQL database (``shared``), a map in memory is only used
while it is built from the mission's latest snapshot: every read checks the latest snapshot's
id and reloads when another replica has added one, and a scan locks the mission's row
(``SELECT ... FOR UPDATE``) while it reads the latest snapshot, applies itself and commits, so
scans posted to two replicas at once are applied one after the other, never both to one map.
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
    snapshot_id: int | None = None  # the snapshot this map is (None: the prior, no scan yet)


@dataclass(frozen=True)
class Ingested:
    scan_id: int
    peak: Peak
    cells_in_view: int
    detections_used: int
    values: np.ndarray  # the map after this scan, flat (n * n,): what an adaptive flight is sent


class MapStore:
    """The missions' maps; thread-safe (one lock per mission)."""

    def __init__(self, sessions: sessionmaker[Session], *, shared: bool = False) -> None:
        self._sessions = sessions
        self._shared = shared  # other replicas may add snapshots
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
        with self._lock(mission_id), self._sessions.begin() as session:
            if self._shared:  # other replicas add snapshots: apply this scan on the latest, row locked
                if session.scalar(select(Mission.id).where(Mission.id == mission_id).with_for_update()) is None:
                    raise NotFound(f"no mission with id {mission_id}")
                live = self._load_in(session, mission_id)
            else:
                live = self._maps.get(mission_id) or self._load_in(session, mission_id)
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
            row = Scan(mission_id=mission_id, time_s=time_s, position_m=list(position_m),
                       heading_deg=heading_deg, detections_m=[list(d) for d in detections_m],
                       peak={"position_m": list(peak.position_m), "cell": peak.cell_index,
                             "probability": peak.probability})
            session.add(row)
            session.flush()
            snapshot = MapSnapshot(mission_id=mission_id, scan_id=row.id, time_s=time_s, body=updated.to_json())
            session.add(snapshot)
            session.flush()
            scan_id, snapshot_id = row.id, snapshot.id
        # only once committed does the new map replace the live one
        with self._guard:
            self._maps[mission_id] = LiveMap(mission=live.mission, pmap=updated, scans=live.scans + 1,
                                             last_scan_time_s=time_s, snapshot_id=snapshot_id)
        return Ingested(scan_id=scan_id, peak=peak, cells_in_view=report.cells_in_view,
                        detections_used=report.detections_used, values=updated.flat)

    def _load(self, mission_id: int) -> LiveMap:
        live = self._maps.get(mission_id)
        if live is not None and not self._shared:
            return live
        with self._sessions() as session:
            return self._load_in(session, mission_id)

    def _load_in(self, session: Session, mission_id: int) -> LiveMap:
        """The map from the mission's latest snapshot (the one in memory while it is that one)."""
        live = self._maps.get(mission_id)
        latest = session.scalar(select(func.max(MapSnapshot.id)).where(MapSnapshot.mission_id == mission_id))
        if live is not None and live.snapshot_id == latest:
            return live
        row = session.get(Mission, mission_id)
        if row is None:
            raise NotFound(f"no mission with id {mission_id}")
        mission = parse_mission(row.body)
        snap = None if latest is None else session.get(MapSnapshot, latest)
        count = session.scalar(select(func.count()).select_from(Scan).where(Scan.mission_id == mission_id))
        if snap is None:
            live = LiveMap(mission=mission, pmap=mission_map(mission), scans=0, last_scan_time_s=None)
        else:
            live = LiveMap(mission=mission, pmap=ProbabilityMap.from_json(snap.body),
                           scans=int(count or 0), last_scan_time_s=snap.time_s, snapshot_id=snap.id)
        with self._guard:
            self._maps[mission_id] = live
        return live
