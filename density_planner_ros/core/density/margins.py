"""A checkpoint's calibrated error margin, read from its metadata: the bound the checks
inflate obstacles by (measured by :mod:`density_planner_ros.core.density.calibration`).

Plain numpy on the metadata dictionary: a check reads it per plan, without the network.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np


@dataclass(frozen=True)
class CalibrationBounds:
    """A calibration record's bounds for steps 1..steps, parsed once: (2, steps) arrays of
    the first-segment and chained bounds over all draws and per speed floor."""

    all_draws: np.ndarray
    #: (floor [m/s], bounds) of the well-formed ``by_min_speed`` records, floors ascending
    floors: tuple[tuple[float, np.ndarray], ...] = ()

    def at(self, min_speed: float | None) -> np.ndarray:
        """The bounds of the largest floor at or below ``min_speed`` (the all-draws ones
        below every floor, or without a speed). Shared arrays: not to be written."""
        best, best_floor = self.all_draws, None
        if min_speed is not None and math.isfinite(min_speed):
            for floor, bounds in self.floors:
                if floor <= min_speed and (best_floor is None or floor > best_floor):
                    best, best_floor = bounds, floor
        return best


def calibration_bounds(metadata: Mapping[str, Any], steps: int,
                       fingerprint: str | None = None) -> CalibrationBounds | None:
    """The :class:`CalibrationBounds` of a checkpoint's calibration, or None when the
    metadata has none (a malformed record counts as none) or, given the model's
    ``fingerprint``, when the record was made for another model (other weights, another
    training box or config). A malformed speed-floor record is left out."""
    cal = metadata.get("calibration") if isinstance(metadata, Mapping) else None
    if not isinstance(cal, Mapping):
        return None
    if fingerprint is not None and cal.get("fingerprint") != fingerprint:
        return None
    arr = _bounds(cal, steps)
    if arr is None:
        return None
    floors = []
    records = cal.get("by_min_speed")
    for rec in records if isinstance(records, list) else []:
        floor = rec.get("min_speed") if isinstance(rec, Mapping) else None
        if isinstance(floor, (int, float)) and not isinstance(floor, bool) \
                and math.isfinite(floor):
            b = _bounds(rec, steps)
            if b is not None:
                floors.append((float(floor), b))
    return CalibrationBounds(arr, tuple(sorted(floors, key=lambda f: f[0])))


def stored_margin(metadata: Mapping[str, Any], steps: int, fingerprint: str | None = None,
                  min_speed: float | None = None) -> np.ndarray | None:
    """(2, steps) bounds of a checkpoint's calibration for steps 1..steps of a plan's first
    segment (row 0) and of its later segments (row 1), or None (:func:`calibration_bounds`).

    ``min_speed``: the plan's lowest reference speed; the bounds are then those of the
    record's largest speed floor at or below it (``by_min_speed``, :mod:`.calibration`),
    where the record has a well-formed one, else those over all draws."""
    bounds = calibration_bounds(metadata, steps, fingerprint)
    return None if bounds is None else bounds.at(min_speed).copy()


def segment_rows(bounds: np.ndarray, segments: int) -> np.ndarray:
    """(segments, L) the rows of a bound for each segment of a plan: a (2, L) bound's first
    row for segment 0 and its chained row after it, or a bound of one row per segment."""
    return bounds[np.minimum(np.arange(segments), bounds.shape[0] - 1)]


def _bounds(rec: Mapping[str, Any], steps: int) -> np.ndarray | None:
    """A calibration record's (2, steps) first-segment and chained bounds (None when
    missing, too short, negative or not finite)."""
    try:
        arr = np.asarray([rec.get("first_segment"), rec.get("chained_segments")], dtype=float)
    except (TypeError, ValueError):
        return None
    if (arr.ndim != 2 or arr.shape[1] < steps or not np.all(np.isfinite(arr))
            or np.any(arr < 0)):
        return None
    return arr[:, :steps].copy()
