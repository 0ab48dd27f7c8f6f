"""The executed segments of a demo run, for its picture: which plan segment the robot ran,
its verified risk bound, and its learned reachable set with the density.

Each ``segment_start`` event names the plan and segment the robot began; the plan's states
and controls (``/safe_trajectory``) give that segment, its report (``/safe_risk_report``)
the segment's risk bound as verified. The reachable set is the shipped network's flow of
seeded draws of the segment's initial uncertainty (:func:`core.risk.reachable_points`): the
world's start-up uncertainty for the first segment, afterwards the estimate's
(``estimate_std_scale`` x it, as the simulator publishes it), around the reference start.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np


@dataclass
class ExecutedSegment:
    """One segment the robot ran."""

    plan_id: int
    index: int                  #: within its plan
    states: np.ndarray          #: (L+1, n) reference states
    controls: np.ndarray        #: (1, m)
    risk_upper: float | None    #: the verified bound of this segment (its plan's report)
    first: bool                 #: the run's first segment (start-up uncertainty)


def executed_segments(events: Sequence[Mapping[str, Any]], plans: Mapping[int, np.ndarray],
                      controls: Mapping[int, np.ndarray], reports: Mapping[int, Mapping],
                      steps_per_segment: int) -> list[ExecutedSegment]:
    """The segments in the order the robot began them (module doc)."""
    L = int(steps_per_segment)
    out: list[ExecutedSegment] = []
    for ev in events:
        if ev.get("event") != "segment_start":
            continue
        pid, k = int(ev.get("plan_id", 0)), int(ev.get("index", ev.get("segment", 0)))
        if pid not in plans or pid not in controls or not 0 <= k < len(controls[pid]):
            continue
        bounds = reports.get(pid, {}).get("risk_upper") or []
        out.append(ExecutedSegment(pid, k, np.asarray(plans[pid][k * L:(k + 1) * L + 1]),
                                   np.asarray(controls[pid][k:k + 1]),
                                   float(bounds[k]) if k < len(bounds) else None, not out))
    return out


def reachable_sets(world: Any, segments: Sequence[ExecutedSegment], samples: int = 120,
                   stride: int = 5, std_scale: float = 0.5, seed: int = 0
                   ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per segment: positions (k*n, p) of its learned reachable set and their log
    densities (k*n,) (module doc); empty arrays where the flow cannot follow it."""
    # torch: the network flow is loaded only when a picture is drawn
    from density_planner_ros.core.density.flow import make_flow
    # local: torch (core.risk) and scipy (scenario)
    from density_planner_ros.core.risk import reachable_points
    from density_planner_ros.core.world.scenario import build_scenario
    cfg = world.config
    flow = make_flow("network", cfg)
    unc = world.uncertainty
    out = []
    for seg in segments:
        std = list(unc.std) if seg.first else [std_scale * v for v in unc.std]
        try:
            sc = build_scenario(cfg, seg.states[0], seg.controls, len(seg.states) - 1, [],
                                initial_std=std, disturbance_bounds=list(unc.disturbance_bounds),
                                threshold=world.threshold, horizon=flow.horizon)
            chunks = reachable_points(sc, flow, samples, stride, seed)
            pos = np.concatenate([c[0].reshape(-1, c[0].shape[-1]) for c in chunks])
            rho = np.concatenate([c[1].reshape(-1) for c in chunks])
        except Exception:  # a segment the flow cannot follow is drawn without its set
            pos, rho = np.zeros((0, cfg.position_dim)), np.zeros(0)
        out.append((pos, rho))
    return out
