"""What a camera frame reports to the map, and what the map reports back.

Shapes and frames follow the package convention (``estimator/__init__.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from estimator.errors import EstimatorError, ScanError


@dataclass(frozen=True)
class Scan:
    """One camera frame: pose at ``time_s`` and the reported detections ``(k, 2)`` metres.

    An empty ``detections_xy_m`` is a valid no-detection scan. The vehicle may
    be anywhere, inside the area or not.
    """

    time_s: float
    vehicle_xy_m: np.ndarray
    psi_rad: float
    detections_xy_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    def __post_init__(self) -> None:
        if not is_number(self.time_s) or not math.isfinite(self.time_s):
            raise ScanError(f"scan time_s must be a finite number, got {self.time_s!r}")
        if not is_number(self.psi_rad) or not math.isfinite(self.psi_rad):
            raise ScanError(f"scan psi_rad must be a finite number, got {self.psi_rad!r}")
        pos = float_array(self.vehicle_xy_m, "scan vehicle_xy_m")
        if pos.shape != (2,) or not np.isfinite(pos).all():
            raise ScanError(f"scan vehicle_xy_m must be two finite numbers [x, y], got {pos.tolist()}")
        det = float_array(self.detections_xy_m, "scan detections_xy_m")
        if det.size == 0:
            det = np.zeros((0, 2))
        if det.ndim != 2 or det.shape[1] != 2:
            raise ScanError(f"scan detections_xy_m must have shape (k, 2), got {det.shape}")
        if not np.isfinite(det).all():
            raise ScanError("scan detections_xy_m must be finite")
        for arr in (pos, det):
            arr.setflags(write=False)
        object.__setattr__(self, "vehicle_xy_m", pos)
        object.__setattr__(self, "detections_xy_m", det)
        object.__setattr__(self, "time_s", float(self.time_s))
        object.__setattr__(self, "psi_rad", float(self.psi_rad))


@dataclass(frozen=True)
class CorrectionReport:
    """What one correction did.

    ``cells_in_view``: cells updated by eq. 4.6. ``detections_used``: detection
    cells in view (y = 1). ``detections_ignored``: detections whose nearest
    node is out of view (p_D = 0 there, eq. 4.6 is undefined; the camera model
    says it cannot have seen them), ignored. ``degenerate``: the measurement
    would have removed all mass; the map was left as it was.
    """

    cells_in_view: int
    detections_used: int
    detections_ignored: int
    degenerate: bool
    message: str


@dataclass(frozen=True)
class Peak:
    """Most probable cell: position ``[x, y]`` metres, flat index, probability."""

    position_m: tuple[float, float]
    cell_index: int
    probability: float


def float_array(value: Any, name: str, *, error: type[EstimatorError] = ScanError) -> np.ndarray:
    """``value`` as a new float array, or ``error`` naming ``name``."""
    try:
        return np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise error(f"{name} must be numbers, got {value!r}") from None


def is_number(value: Any) -> bool:
    """A real number (bools excluded)."""
    return not isinstance(value, bool) and isinstance(value, int | float | np.integer | np.floating)
