"""What happened in a recorded run: the true robot's path (``/odom``), its clearance to the
obstacles, collision, goal and time (``/sim_events``), and which plan was executed when."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from density_planner_ros.analysis.bag_eval.reading import (BagContents, odom_in_frame,
                                                           scenario_obstacles)
from density_planner_ros.core.world.geometry import Obstacle, clearance, inside

#: events that start executing a plan: accepted at a hold, or on the move
_STARTS = ("executing", "continued")


@dataclass
class RunOutcome:
    """The executed run: the path in the scenario's frame and what it came to."""

    path: np.ndarray                 #: true states (/odom) in the scenario's frame
    path_t: np.ndarray               #: their receive times from the bag start (s)
    obstacles: tuple[Obstacle, ...]
    goal: np.ndarray
    goal_tolerance: float
    run: dict[str, Any]              #: the report's ``run`` entry
    clear: np.ndarray                #: (odom, obstacles) surface distances
    #: plan_id -> executed windows (from ns, to ns, segments)
    windows: dict[int, list[tuple[int, int, int]]] = field(default_factory=dict)

    def executed(self, contents: BagContents, plan_id: int) -> tuple[bool, int, float | None,
                                                                      bool]:
        """(executed at all, segments executed, minimum clearance while executing it,
        whether the robot was inside an obstacle then) for one plan."""
        p = contents.config.position_dim
        pos = self.path[:, :p]
        wins = self.windows.get(plan_id, [])
        clear_min, hit, segs = None, False, 0
        for ta, tb, n in wins:
            segs += n
            sel = [i for i, (to, _) in enumerate(contents.odom) if ta <= to <= tb]
            if sel and self.obstacles:
                clear_min = min(clear_min if clear_min is not None else math.inf,
                                float(np.min(self.clear[sel])))
                hit = hit or bool(np.any(inside(pos[sel], self.obstacles)))
        return bool(wins), segs, clear_min, hit


def run_outcome(contents: BagContents) -> RunOutcome:
    """The path, clearance, collision, goal and executed windows of a bag's run, against the
    latest ``/scenario``'s obstacles and goal."""
    config, events, t0 = contents.config, contents.events, contents.t0
    p = config.position_dim
    last = contents.scenarios[-1][1]
    path = odom_in_frame(contents.odom, contents.tf_static, last.header.frame_id, config)
    path_t = np.asarray([(t - t0) * 1e-9 for t, _ in contents.odom])
    obstacles = scenario_obstacles(last, config)
    goal = np.asarray(last.goal, dtype=float)[:p]
    tol = float(last.goal_tolerance)
    final = next((e for _, e in events if e.get("event") in ("goal_reached", "collision")), None)
    pos = path[:, :p] if len(path) else np.zeros((0, p))
    clear = clearance(pos, obstacles) if len(pos) and obstacles else np.zeros((len(pos), 0))
    min_clear = float(np.min(clear)) if clear.size else None
    collided = bool(np.any(inside(pos, obstacles))) if len(pos) and obstacles else False
    final_dist = float(np.linalg.norm(pos[-1] - goal)) if len(pos) else None
    executing = [e for _, e in events if e.get("event") in _STARTS]
    run = {"outcome": final["event"] if final else "unfinished",
           "goal_reached": bool((final and final["event"] == "goal_reached")
                                or (final_dist is not None and final_dist <= tol)),
           "collision": bool(collided or (final and final["event"] == "collision")),
           "sim_time_s": final.get("sim_time") if final else None,
           "bag_duration_s": contents.duration_s,
           "time_to_outcome_s": (final["_t"] - t0) * 1e-9 if final else None,
           "path_length_m": float(np.sum(np.linalg.norm(np.diff(pos, axis=0), axis=1)))
           if len(pos) > 1 else 0.0,
           "min_clearance_m": min_clear, "final_goal_distance_m": final_dist,
           "goal": goal.tolist(), "goal_tolerance": tol,
           "executed_plans": len(executing), "odom_messages": len(contents.odom),
           "obstacles": [o.to_dict() for o in obstacles]}
    # executed windows of each plan: from its start event to the next plan, hold or finish
    windows: dict[int, list[tuple[int, int, int]]] = {}
    for i, (t, e) in enumerate(events):
        if e.get("event") not in _STARTS:
            continue
        end = next((t2 for t2, e2 in events[i + 1:] if e2.get("event") in
                    _STARTS + ("holding", "goal_reached", "collision")), None)
        windows.setdefault(int(e["plan_id"]), []).append(
            (t, end if end is not None else 2**63, int(e.get("segments", 0))))
    return RunOutcome(path, path_t, obstacles, goal, tol, run, clear, windows)
