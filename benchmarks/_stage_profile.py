"""Where the milliseconds of a check go, for the benchmark scripts: the functions of each
stage are wrapped with a clock that charges each call its own time minus that of the
wrapped calls inside it, so every millisecond of an estimate is charged to exactly one
stage (network forward, the true loop's error flow, the look-ahead, clearances and hit
counts, grid tests, re-simulation, proposal, tally; the rest of it is bookkeeping). The
clock reads this thread's CPU time: on a shared machine a check's own work, without the
time slices other jobs took from it (which a wall clock would charge to whichever stage
was running).

:meth:`StageClock.install` wraps the classes' methods for the rest of the process: a
script times its checks first, or profiles in a process of its own.
"""
from __future__ import annotations

import statistics
import time
from collections import defaultdict
from typing import Callable

from density_planner_ros.core.density.network import DensityNet
from density_planner_ros.core.model.systems import TrackingSystem
from density_planner_ros.core.risk import importance
from density_planner_ros.core.risk.importance import ImportanceEstimator, TrajectoryEstimator
from density_planner_ros.core.risk.plan_geometry import PlanGeometry
from density_planner_ros.core.risk.proposals import Proposal
from density_planner_ros.core.world.occupancy import OccupancyMap

#: (stage, [(class, method)]) the profile charges; the rest of an estimate is bookkeeping
STAGES = [
    ("network forward", [(DensityNet, "errors_at")]),
    ("error flow (true loop)", [(TrackingSystem, "error_flow")]),
    ("look-ahead (corners, network included)", [(PlanGeometry, "_lookahead")]),
    ("clearances and hit counts", [(PlanGeometry, "_clearances"), (PlanGeometry, "hits"),
                                   (PlanGeometry, "set_reach")]),
    ("grid tests", [(OccupancyMap, "collides"), (OccupancyMap, "clearance"),
                    (OccupancyMap, "locate")]),
    ("re-simulation", [(PlanGeometry, "_resimulate")]),
    ("proposal", [(ImportanceEstimator, "_coordinate_search"),
                  (ImportanceEstimator, "_components"), (ImportanceEstimator, "_final_size"),
                  (Proposal, "draw"), (Proposal, "pdf"), (Proposal, "weights")]),
    ("tally and result", [(TrajectoryEstimator, "_fill"), (TrajectoryEstimator, "_tally")]),
]
#: every stage's name and the two the clock derives, in the tables' order
COLUMNS = [s for s, _ in STAGES] + ["bookkeeping", "total"]

#: stages whose wrapped calls inside them stay theirs (the true loop's hit counts are the
#: re-simulation's), except the leaves (the network, the true loop's error flow); the
#: look-ahead keeps even the leaves (its network pushes are the corners')
INHERITED, LEAVES = {"re-simulation"}, {"network forward", "error flow (true loop)"}
ABSORBING = {"look-ahead (corners, network included)"}


class StageClock:
    """Exclusive time per stage: a wrapped call is charged its own time less that of the
    wrapped calls it makes (a stack of the children's times)."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = defaultdict(float)
        self._children: list[float] = []
        self._stages: list[str] = []

    def install(self) -> None:
        for stage, methods in STAGES:
            for owner, name in methods:
                setattr(owner, name, self._wrap(getattr(owner, name), stage))
        # the clock's stacks are one thread's: the chunks of a large estimate are counted
        # on this thread alone (the same sums, bitwise), so the profile is one core's work
        importance.tally_workers = lambda chunks: 1

    def _wrap(self, fn, stage: str):
        def timed(*args, **kwargs):
            outer = self._stages[-1] if self._stages else None
            own = (outer if outer in ABSORBING
                   or (outer in INHERITED and stage not in LEAVES) else stage)
            t0 = time.thread_time()
            self._children.append(0.0)
            self._stages.append(own)
            try:
                return fn(*args, **kwargs)
            finally:
                elapsed = time.thread_time() - t0
                self._stages.pop()
                self.totals[own] += elapsed - self._children.pop()
                if self._children:
                    self._children[-1] += elapsed
        return timed

    def profile(self, check: Callable[[int], object], seeds) -> dict[str, float]:
        """Median CPU milliseconds per stage of ``check(seed)`` (one check) over ``seeds``:
        the ``COLUMNS``, ``total`` the whole call's."""
        rows = []
        for s in seeds:
            self.totals.clear()
            t0 = time.thread_time()
            check(s)
            total = time.thread_time() - t0
            row = dict(self.totals)
            row["bookkeeping"] = total - sum(row.values())
            row["total"] = total
            rows.append(row)
        return {c: 1000 * statistics.median(r.get(c, 0.0) for r in rows) for c in COLUMNS}


def print_profile(rows: dict[str, dict[str, float]], what: str) -> None:
    """A table of per-stage medians [CPU ms], one row per case (``what`` names the column)."""
    print(f"| {what} | " + " | ".join(COLUMNS) + " |\n|---|" + "---|" * len(COLUMNS))
    for case, med in rows.items():
        print(f"| {case} | " + " | ".join(f"{med[c]:.2f} ms" for c in COLUMNS) + " |")
