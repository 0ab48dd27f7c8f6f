"""A checkpoint's calibrated error margin, read from its metadata: the bound the checks
inflate obstacles by (measured by :mod:`density_planner_ros.core.density.calibration`).

Plain numpy on the metadata dictionary: a check reads it per plan, without the network.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np


def stored_margin(metadata: Mapping[str, Any], steps: int, fingerprint: str | None = None,
                  min_speed: float | None = None) -> np.ndarray | None:
    """(2, steps) bounds of a checkpoint's calibration for steps 1..steps of a plan's first
    segment (row 0) and of its later segments (row 1), or None when the metadata has none
    (a malformed record counts as none) or, given the model's ``fingerprint``, when the
    record was made for another model (other weights, another training box or config).

    ``min_speed``: the plan's lowest reference speed; the bounds are then those of the
    record's largest speed floor at or below it (``by_min_speed``, :mod:`.calibration`),
    where the record has a well-formed one, else those over all draws."""
    cal = metadata.get("calibration") if isinstance(metadata, Mapping) else None
    if not isinstance(cal, Mapping):
        return None
    if fingerprint is not None and cal.get("fingerprint") != fingerprint:
        return None
    arr = _bounds(cal, steps)
    if arr is None or min_speed is None or not math.isfinite(min_speed):
        return arr
    floors = cal.get("by_min_speed")
    best: tuple[float, np.ndarray] | None = None
    for rec in floors if isinstance(floors, list) else []:
        floor = rec.get("min_speed") if isinstance(rec, Mapping) else None
        if (isinstance(floor, (int, float)) and not isinstance(floor, bool)
                and floor <= min_speed and (best is None or floor > best[0])):
            b = _bounds(rec, steps)
            if b is not None:
                best = (float(floor), b)
    return arr if best is None else best[1]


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
