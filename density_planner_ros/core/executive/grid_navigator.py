"""The office demo's navigator, without ROS (``nodes/grid_navigator.py`` adapts it).

It plays the part of a Nav2 stack for ``density-planner demo --map office``: at every hold
of the simulator it plans a path on the occupancy grid from the hold's estimate to the goal
(:func:`~density_planner_ros.core.planning.grid_planner.plan_grid_path`, shortest at
``clearance``), has the path monitor check it, and repairs it while the monitor says
unsafe: the next attempt re-plans with the next, larger clearance-cost weight
(``clearance_weights``), which pulls the path to the middle of doorways and corridors, the
way a Nav2 user raises the inflation cost. The first path the monitor certifies is
executed; when every weight gives an unsafe or invalid path the robot keeps holding and
the navigator tries again at the next hold announcement.

:class:`GridNavigator` is a state machine over plain data: :meth:`begin` at a hold gives
the first path to check, :meth:`judge` takes the monitor's verdict on it and gives the
next path, or says to execute or to give up. Every attempt is kept in ``attempts`` for the
demo's summary.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from density_planner_ros.core.model.config import ConfigError
from density_planner_ros.core.planning.grid_planner import plan_grid_path
from density_planner_ros.core.world.occupancy import OccupancyMap
from density_planner_ros.core.model.settings import setting, validate_settings


@dataclass(frozen=True)
class NavigatorSettings:
    """The grid planner's clearance and the repair's weights (node parameters)."""

    clearance: float = setting(0.2, "Clearance of the planned paths from occupied cells "
                               "(the footprint plus a margin)", unit="m", range=(0.0, 5.0))
    clearance_weights: tuple = setting(
        (0.0, 2.0, 5.0, 10.0), "Clearance-cost weights tried in turn while the path monitor "
        "reports the path unsafe (0: the shortest path)")
    spacing: float = setting(0.1, "Pose spacing of the planned paths", unit="m",
                             range=(0.01, 1.0))

    def __post_init__(self) -> None:
        validate_settings(self)
        w = self.clearance_weights
        if not w or any(isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0
                        for v in w):
            raise ConfigError(f"clearance_weights must be non-negative numbers, got {w!r}")


@dataclass
class Attempt:
    """One path of a hold and the monitor's verdict on it."""

    hold_id: int
    weight: float
    poses: np.ndarray
    safe: bool | None = None
    risk_upper: float = float("nan")
    reason: str = ""


@dataclass
class Step:
    """What to do next: ``check`` a path, ``execute`` the last one, or ``give_up``."""

    action: str
    poses: np.ndarray | None = None
    reason: str = ""


@dataclass
class GridNavigator:
    """Plans, has checked and repairs paths to ``goal`` on ``grid`` (module doc)."""

    grid: OccupancyMap
    goal: tuple[float, float]
    settings: NavigatorSettings = NavigatorSettings()
    attempts: list[Attempt] = field(default_factory=list)
    _hold: int = 0
    _start: tuple[float, float] = (0.0, 0.0)
    _next: int = 0

    def begin(self, hold_id: int, start_xy) -> Step:
        """A hold at ``start_xy``: the first path to check (or give up: no path)."""
        self._hold, self._start, self._next = int(hold_id), tuple(map(float, start_xy)), 0
        return self._attempt()

    def judge(self, safe: bool, risk_upper: float, reason: str = "", valid: bool = True
              ) -> Step:
        """The monitor's verdict on the last path: execute it, or the next path, or give up.
        An invalid check is no verdict on the path (the monitor had no estimate or grid
        yet, say): the hold's attempts end here, and the hold is tried again at its next
        announcement."""
        a = self.attempts[-1]
        a.safe, a.risk_upper, a.reason = bool(safe and valid), float(risk_upper), reason
        if a.safe:
            return Step("execute", a.poses)
        if not valid:
            return Step("give_up", reason=f"the monitor could not check the path: {reason}")
        return self._attempt()

    @property
    def repaired(self) -> bool:
        """Whether the last executed path came after an unsafe one of the same hold."""
        mine = [a for a in self.attempts if a.hold_id == self._hold]
        return len(mine) > 1 and bool(mine[-1].safe)

    def _attempt(self) -> Step:
        weights = self.settings.clearance_weights
        while self._next < len(weights):
            w = float(weights[self._next])
            self._next += 1
            try:
                poses = plan_grid_path(self.grid, self._start, self.goal,
                                       self.settings.clearance, clearance_weight=w,
                                       spacing=self.settings.spacing)
            except ConfigError as exc:
                self.attempts.append(Attempt(self._hold, w, np.zeros((0, 3)), False,
                                             reason=f"no path: {exc}"))
                continue
            self.attempts.append(Attempt(self._hold, w, poses))
            return Step("check", poses)
        why = "; ".join(f"weight {a.weight:g}: {a.reason or 'unsafe'}"
                        for a in self.attempts if a.hold_id == self._hold)
        return Step("give_up", reason=f"no certified path from this hold ({why})")
