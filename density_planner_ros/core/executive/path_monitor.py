"""The path monitor's checks, without ROS (``nodes/path_monitor.py`` adapts it).

A Nav2 stack (or any planner) publishes plans as nav_msgs/Path and its world as
nav_msgs/OccupancyGrid (the costmaps, a map server). :class:`PathMonitor` answers, for
each path, how likely the robot is to touch an occupied cell while it follows that path,
given the localisation uncertainty -- the probabilistic counterpart of Nav2's collision
monitor (docs/nav2_monitor.md):

1. the path's poses go into the grid's frame through TF (``frames``: child -> (parent,
   planar pose), :func:`~density_planner_ros.core.executive.odometry.relative_pose`);
2. they become the car's reference, piecewise-constant (v, omega) per segment within the
   control limits (:func:`~density_planner_ros.core.world.path_reference.reference_from_path`):
   timed by the poses' stamps when they increase, by the speed profile when they are all
   equal (Nav2's planners stamp every pose alike); it starts at the path's first pose,
   heading as the robot's estimate does (without an estimate: along the path's first 0.1 m,
   :func:`first_heading_along`, since planners often leave the poses' yaws unset), and
   turns onto the path within ``speed_max_deviation``;
3. the estimator checks that reference against the grid (and any circles) from the
   localisation estimate: its covariance is the initial uncertainty, its offset from the
   path's first pose the mean of the initial error.

Never a false safe: an empty or one-pose path, NaN poses or stamps, stamps that neither
increase nor are all equal, a path the car cannot follow within its limits, a frame with
no transform to the grid's, a grid that is unusable (zero resolution, data of the wrong
size) or missing, a path that starts farther than ``start_tolerance`` from the estimate:
each gives an invalid result with a one-line reason. An unusable grid replaces the last
usable one (every check is invalid until a usable grid arrives), as the risk_estimator
does with an unusable /scenario.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from density_planner_ros.core.executive.certificate import one_line, start_problem
from density_planner_ros.core.model.config import ConfigError, SystemConfig
from density_planner_ros.core.world.geometry import Obstacle
from density_planner_ros.core.world.occupancy import (OccupancyMap, load_map_yaml, map_path,
                                                     occupancy_from_message_fields)
from density_planner_ros.core.executive.odometry import relative_pose, states_in_frame
from density_planner_ros.core.world.path_reference import (PathReference, SpeedProfile,
                                                     reference_from_path)
from density_planner_ros.core.risk.result import RiskResult
from density_planner_ros.core.world.scenario import MAX_SEGMENTS, RiskScenario, build_scenario
from density_planner_ros.core.model.settings import nested, setting, validate_settings
from density_planner_ros.core.model.systems import TrackingSystem
from density_planner_ros.core.model.uncertainty import InitialUncertainty

UNKNOWN_CHOICES = ("occupied", "free")


@dataclass(frozen=True)
class PathMonitorSettings:
    """What the monitor checks paths against and how it times them (node parameters)."""

    footprint_radius: float = setting(
        0.0, "Robot radius against the occupancy grid: a sample collides when the disc of "
        "this radius around it touches an occupied cell (0 for a Nav2 costmap, already "
        "inflated: its 99 cells mark the inscribed radius)", unit="m", range=(0.0, 5.0))
    occupied_threshold: int = setting(
        99, "OccupancyGrid value at or above which a cell is occupied (Nav2: 100 lethal, 99 "
        "inscribed; map_server: 100)", range=(1, 100))
    unknown: str = setting(
        "occupied", "What unknown cells (-1) and positions outside the grid count as: "
        "occupied (a safety checker's choice) or free", choices=UNKNOWN_CHOICES)
    use_stamps: bool = setting(
        True, "Time the path by its poses' stamps when they increase (all equal: the speed "
        "profile); false: always the speed profile")
    max_segments: int = setting(
        200, "Longest reference accepted [segments of the network horizon]",
        range=(1, MAX_SEGMENTS))
    start_tolerance: float = setting(
        0.5, "A path must start within this distance of the localisation estimate",
        unit="m", range=(0.0, 1e4))
    start_heading_tolerance: float = setting(
        1.0, "... and within this heading of it (a Nav2 path's first pose often keeps the "
        "goal's or the path's heading)", unit="rad", range=(0.0, math.pi))
    speed: SpeedProfile = nested(SpeedProfile, "speed profile of untimed paths",
                                 prefix="speed_")

    def __post_init__(self) -> None:
        validate_settings(self)


@dataclass(frozen=True)
class PathInput:
    """A nav_msgs/Path as plain data: poses (K, 3) [x, y, yaw] in ``frame_id``, their
    stamps [s] (K,) (absolute is fine; all equal: untimed)."""

    plan_id: int
    frame_id: str
    poses: np.ndarray
    stamps: np.ndarray | None = None


@dataclass(frozen=True)
class GridInput:
    """A nav_msgs/OccupancyGrid as plain data (origin: x, y, yaw of cell (0, 0)'s corner)."""

    frame_id: str
    width: int
    height: int
    resolution: float
    origin: tuple[float, float, float]
    data: Sequence[int]


@dataclass
class PathCheck:
    """A check's outcome: the result (invalid with a reason when it could not be made), the
    reference it was made for and the path in the grid's frame (None when refused before)."""

    result: RiskResult
    reference: PathReference | None = None
    scenario: RiskScenario | None = None


class PathMonitor:
    """Checks paths against the latest grid; the estimator and flow model are given."""

    def __init__(self, config: SystemConfig, settings: PathMonitorSettings, estimator: Any,
                 flow: Any, threshold: float):
        if not config.planar:
            raise ConfigError(f"the path monitor follows nav_msgs/Path with a planar robot; "
                              f"the {config.system} has no planar path to follow")
        self.config, self.settings = config, settings
        self.estimator, self.flow, self.threshold = estimator, flow, float(threshold)
        self.system = TrackingSystem(config)
        self.grid: OccupancyMap | None = None
        self.grid_problem = "no occupancy grid received yet"
        self.circles: tuple[Obstacle, ...] = ()

    # ------------------------------------------------------------------ world
    def set_grid(self, grid: GridInput) -> str:
        """Take a new grid; returns "" or why it is unusable (then no grid is in force)."""
        try:
            omap = occupancy_from_message_fields(
                grid.width, grid.height, grid.resolution, grid.origin, grid.data,
                grid.frame_id or "map", occupied_threshold=self.settings.occupied_threshold,
                unknown=self.settings.unknown)
        except ConfigError as exc:
            return self.drop_grid(str(exc))
        self.use_grid(omap)
        return ""

    def load_map(self, name_or_path: str) -> OccupancyMap:
        """Check against a map_server map (YAML + PGM, or a shipped map's name) from now on,
        its cells judged by the settings' ``occupied_threshold`` and ``unknown`` as a grid
        message's are; :class:`ConfigError` when it cannot be read."""
        omap = load_map_yaml(map_path(name_or_path),
                             occupied_threshold=self.settings.occupied_threshold,
                             unknown=self.settings.unknown)
        self.use_grid(omap)
        return omap

    def use_grid(self, omap: OccupancyMap) -> None:
        """Check against ``omap`` from now on (a grid already built, e.g. from a map file)."""
        self.grid, self.grid_problem = omap, ""

    def drop_grid(self, why: str) -> str:
        """The latest grid is unusable (``why``): none is in force until a usable one
        arrives; returns the reason every check then gives."""
        self.grid = None
        self.grid_problem = f"the latest occupancy grid is unusable: {why}"
        return self.grid_problem

    # ------------------------------------------------------------------ checks
    def check(self, path: PathInput, frames: Mapping[str, tuple[str, np.ndarray]],
              estimate: np.ndarray | None = None,
              uncertainty: InitialUncertainty | None = None,
              estimate_frame: str | None = None) -> PathCheck:
        """The risk of following ``path`` from ``estimate`` (x, y, yaw in
        ``estimate_frame``; None: from the path's first pose) with ``uncertainty`` (None:
        the config's default)."""
        try:
            grid = self._grid()
            poses = first_heading_along(self._in_frame(path.poses, path.frame_id,
                                                       grid.frame_id, frames, "path"))
            est = None
            if estimate is not None and poses.shape[0]:
                est = self._in_frame(np.asarray(estimate, float)[None], estimate_frame or
                                     grid.frame_id, grid.frame_id, frames, "estimate")[0]
                s = self.settings
                why = start_problem("path", poses[0], est, 2, s.start_tolerance,
                                    s.start_heading_tolerance, "localisation estimate")
                if why:
                    raise ConfigError(why)
                poses = poses.copy()
                poses[0, 2] = est[2]          # the reference starts as the robot heads
            stamps = self._timing(path.stamps, poses.shape[0])
            ref = reference_from_path(self.config, poses, stamps, self.settings.speed,
                                      steps_per_segment=self.flow.horizon,
                                      max_segments=self.settings.max_segments)
            mean = None if est is None else self.system.error(est, ref.start).tolist()
            unc = uncertainty or InitialUncertainty.from_config(self.config)
            scenario = build_scenario(
                self.config, ref.start, ref.controls, ref.steps_per_segment, list(self.circles),
                initial_std=list(unc.std), disturbance_bounds=list(unc.disturbance_bounds),
                initial_mean=mean, threshold=self.threshold, horizon=self.flow.horizon,
                occupancy=grid, footprint_radius=self.settings.footprint_radius, path=ref)
        except ConfigError as exc:
            return PathCheck(RiskResult(self.estimator.name, "", self.estimator.samples,
                                        self.threshold, valid=False, reason=one_line(str(exc)),
                                        invalid_kind="input"))
        return PathCheck(self.estimator.estimate(scenario, self.flow), ref, scenario)

    def _grid(self) -> OccupancyMap:
        if self.grid is None:
            raise ConfigError(self.grid_problem)
        return self.grid

    @staticmethod
    def _in_frame(poses: np.ndarray, frame: str, target: str,
                  frames: Mapping[str, tuple[str, np.ndarray]], what: str) -> np.ndarray:
        """(K, 3) poses of ``frame`` expressed in ``target`` (empty frame: ``target``)."""
        poses = np.asarray(poses, dtype=float)
        if poses.ndim != 2 or poses.shape[1] != 3:
            raise ConfigError(f"{what} poses must be (K, 3) [x, y, yaw], got shape "
                              f"{poses.shape}")
        frame = frame or target
        if frame == target:
            return poses
        pose = relative_pose(frames, target, frame)
        if pose is None:
            raise ConfigError(f"no transform from the {what}'s frame {frame!r} to the grid's "
                              f"frame {target!r} (on /tf or /tf_static)")
        return states_in_frame(poses, pose, 3)

    def _timing(self, stamps: np.ndarray | None, k: int) -> np.ndarray | None:
        """The stamps to time the path by, or None (untimed); bad stamps are refused."""
        if stamps is None:
            return None
        t = np.asarray(stamps, dtype=float)
        if t.shape != (k,):
            raise ConfigError(f"the path has {k} poses but {t.size} stamps")
        if not np.all(np.isfinite(t)):
            raise ConfigError("the path's stamps are not finite")
        if t.size == 0 or not self.settings.use_stamps or np.all(t == t[0]):
            return None
        return t - t[0]


def first_heading_along(poses: np.ndarray, lookahead: float = 0.1) -> np.ndarray:
    """The poses with the first one's yaw replaced by the direction of travel (towards the
    first pose at least ``lookahead`` m away, else the last): planners often leave the
    poses' yaws unset (identity quaternions), and the reference starts along the path; a
    robot facing elsewhere shows as the heading part of the initial error (its estimate)."""
    if poses.shape[0] < 2 or not np.all(np.isfinite(poses[:, :2])):
        return poses
    d = np.linalg.norm(poses[1:, :2] - poses[0, :2], axis=1)
    far = np.flatnonzero(d >= lookahead)
    k = 1 + (int(far[0]) if far.size else d.size - 1)
    if d[k - 1] == 0:
        return poses
    out = poses.copy()
    out[0, 2] = math.atan2(*(poses[k, 1::-1] - poses[0, 1::-1]))
    return out
