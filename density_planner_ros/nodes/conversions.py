"""Message <-> core conversions, testable without spinning ROS (messages are plain objects).

Conventions (documented in docs/nodes.md):

* ``ReferenceTrajectory.states`` is row-major ``(segments*steps_per_segment + 1) x state_dim``,
  ``controls`` row-major ``segments x control_dim``; ``states[0]`` is the plan's start.
* A state estimate is a ``nav_msgs/Odometry``: pose = (x, y[, z]) and yaw. Its pose
  covariance (6x6 row-major over x, y, z, roll, pitch, yaw, world frame) is the initial
  uncertainty: the tracking-error std of :class:`InitialUncertainty` squared, rotated
  from the robot's body frame (where the error e_x, e_y lives) into the world frame.
  Its twist covariance carries the disturbance bounds as the variance of the uniform
  distribution, b^2/3, at (vx, vx) for d_v, (vz, vz) for d_vz and (wz, wz) for d_w.
  All-zero covariances mean "unknown": the receiver's default uncertainty is used.
* The initial error mean of a risk request is the tracking error of the estimate's pose
  with respect to the trajectory's first state (zero when the plan starts at the estimate).

Every ``*_from_msg`` raises :class:`ConfigError` with a one-line reason for malformed input.
Array lengths are checked against the documented limits of :mod:`core.world.scenario`
(``MAX_SEGMENTS`` segments, ``MAX_STATES`` state rows, ``MAX_OBSTACLES`` obstacles) before
any array of that size is built, and covariances must be symmetric positive semi-definite.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from density_planner_ros.core.executive import certificate as _cert
from density_planner_ros.core.executive.certificate import Certificate, SegmentBound
from density_planner_ros.core.executive.certificate import frame_problem  # noqa: F401  (re-exported)
from density_planner_ros.core.model.config import ConfigError, SystemConfig
from density_planner_ros.core.executive.events import (EVENTS, STATUSES, RunStatus,
                                             SimEventData, event_from_msg)
from density_planner_ros.core.world.geometry import Obstacle, clearance, obstacle_arrays
# heading and uncertainty of an Odometry: shared with the ROS-free bag evaluation
from density_planner_ros.core.executive.odometry import YAW as _YAW, X as _X, Z as _Z
from density_planner_ros.core.executive.odometry import body_rotation, quaternion_yaw
from density_planner_ros.core.executive.odometry import odometry_uncertainty as uncertainty_from_odometry  # noqa: F401
from density_planner_ros.core.world.scenario import MAX_OBSTACLES, MAX_SEGMENTS, MAX_STATES
from density_planner_ros.core.executive.simulator import noisy_estimate  # noqa: F401  (re-exported)
from density_planner_ros.core.model.systems import TrackingSystem
from density_planner_ros.core.model.uncertainty import InitialUncertainty
from density_planner_ros.core.world.demo_worlds import World, build_world
from density_planner_ros.core.world.occupancy import OccupancyMap

if TYPE_CHECKING:  # imported where used: core.risk pulls in torch, nlp_planner casadi
    from density_planner_ros.core.planning.nlp_planner import PlanResult
    from density_planner_ros.core.risk import RiskResult

# ROS messages are plain Python classes: building them needs no running ROS context.
from builtin_interfaces.msg import Time  # noqa: E402
from density_planner_msgs.msg import Obstacle as ObstacleMsg  # noqa: E402
from density_planner_msgs.msg import ReferenceTrajectory, RiskReport, Scenario  # noqa: E402
from density_planner_msgs.msg import ReplanStatus, SimEvent  # noqa: E402
from density_planner_msgs.msg import SegmentRisk as SegmentRiskMsg  # noqa: E402
from geometry_msgs.msg import Point, Quaternion, TransformStamped  # noqa: E402
from nav_msgs.msg import OccupancyGrid, Odometry  # noqa: E402


# ----------------------------------------------------------------- time
def stamp_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def stamp_problem(what: str, stamp: Time, now_ns: int, max_age: float,
                  future_tolerance: float, received_ns: int | None = None) -> str | None:
    """The freshness rule of a message stamp (docs/nodes.md "Freshness";
    :func:`density_planner_ros.core.executive.certificate.stamp_problem_ns`): None when fresh,
    else a one-line reason."""
    return _cert.stamp_problem_ns(what, stamp_to_ns(stamp), now_ns, max_age,
                                  future_tolerance, received_ns)


# ----------------------------------------------------------------- orientation
def yaw_to_quaternion(yaw: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


# ----------------------------------------------------------------- obstacles
def obstacle_to_msg(obstacle: Obstacle) -> ObstacleMsg:
    c = list(obstacle.center) + [0.0] * (3 - obstacle.dim)
    return ObstacleMsg(center=Point(x=float(c[0]), y=float(c[1]), z=float(c[2])),
                       radius=float(obstacle.radius))


def obstacle_from_msg(msg: ObstacleMsg, position_dim: int) -> Obstacle:
    """An Obstacle in the robot's position space (z dropped for 2-D systems)."""
    c = (msg.center.x, msg.center.y, msg.center.z)[:position_dim]
    return Obstacle(tuple(c), msg.radius)  # validates finiteness and radius > 0


def obstacles_to_msg(obstacles: Sequence[Obstacle]) -> list[ObstacleMsg]:
    return [obstacle_to_msg(o) for o in obstacles]


def obstacles_from_msg(msgs: Sequence[ObstacleMsg], position_dim: int) -> tuple[Obstacle, ...]:
    if len(msgs) > MAX_OBSTACLES:
        raise ConfigError(f"{len(msgs)} obstacles exceed the limit of {MAX_OBSTACLES}")
    return tuple(obstacle_from_msg(m, position_dim) for m in msgs)


# ----------------------------------------------------------------- scenario
def world_to_msg(world: World, stamp: Time | None = None, frame_id: str = "map") -> Scenario:
    msg = Scenario()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    msg.system = world.system
    msg.start = [float(v) for v in world.start]
    msg.goal = [float(v) for v in world.goal]
    msg.goal_tolerance = float(world.goal_tolerance)
    msg.obstacles = obstacles_to_msg(world.obstacles)
    return msg


def world_from_msg(msg: Scenario, config: SystemConfig) -> World:
    """A World from a Scenario message (planning horizon and uncertainty: defaults)."""
    if msg.system != config.system:
        raise ConfigError(f"scenario is for system {msg.system!r}, this node runs {config.system!r}")
    return build_world(config, list(msg.start), list(msg.goal), msg.goal_tolerance,
                       list(obstacles_from_msg(msg.obstacles, config.position_dim)))


# ----------------------------------------------------------------- occupancy grids
def occupancy_to_msg(grid: OccupancyMap, stamp: Time | None = None) -> OccupancyGrid:
    """A grid as map_server publishes a map: occupied cells 100, the others 0."""
    m = OccupancyGrid()
    m.header.frame_id = grid.frame_id
    if stamp is not None:
        m.header.stamp = stamp
    m.info.resolution = float(grid.resolution)
    m.info.width, m.info.height = grid.width, grid.height
    m.info.origin.position.x, m.info.origin.position.y = map(float, grid.origin[:2])
    m.info.origin.orientation = yaw_to_quaternion(float(grid.origin[2]))
    m.data = np.where(grid.occupied, 100, 0).astype(np.int8).ravel().tolist()
    return m


# ----------------------------------------------------------------- trajectories
def trajectory_to_msg(config: SystemConfig, states: np.ndarray, controls: np.ndarray,
                      steps_per_segment: int, plan_id: int = 0, stamp: Time | None = None,
                      frame_id: str = "map", planned_from: int = 0) -> ReferenceTrajectory:
    states = np.asarray(states, dtype=float)
    controls = np.atleast_2d(np.asarray(controls, dtype=float))
    _check_shapes(config, states, controls, steps_per_segment)
    msg = ReferenceTrajectory()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    msg.plan_id = int(plan_id)
    msg.planned_from = int(planned_from)
    msg.system = config.system
    msg.dt = float(config.dt)
    msg.steps_per_segment = int(steps_per_segment)
    msg.state_dim = config.state_dim
    msg.control_dim = config.control_dim
    msg.states = states.ravel().tolist()
    msg.controls = controls.ravel().tolist()
    return msg


def trajectory_from_msg(msg: ReferenceTrajectory, config: SystemConfig
                        ) -> tuple[np.ndarray, np.ndarray, int]:
    """(states (N*L+1, n), controls (N, m), L) of a message, validated against ``config``."""
    if msg.system != config.system:
        raise ConfigError(f"trajectory is for system {msg.system!r}, this node runs "
                          f"{config.system!r}")
    if msg.state_dim != config.state_dim or msg.control_dim != config.control_dim:
        raise ConfigError(f"trajectory dims ({msg.state_dim}, {msg.control_dim}) do not match "
                          f"{config.system} ({config.state_dim}, {config.control_dim})")
    if not (math.isfinite(msg.dt) and msg.dt > 0):
        raise ConfigError(f"trajectory dt {msg.dt} is not a positive number")
    if not abs(msg.dt - config.dt) <= 1e-9:
        raise ConfigError(f"trajectory dt {msg.dt} differs from the {config.system} dt {config.dt}")
    L = int(msg.steps_per_segment)
    if L < 1:
        raise ConfigError("steps_per_segment must be >= 1")
    m, n = config.control_dim, config.state_dim
    # lengths first: nothing of an absurd message's size is allocated
    n_ctrl, n_states = len(msg.controls), len(msg.states)
    if n_ctrl == 0:
        raise ConfigError("empty plan: the trajectory has no segments (no controls)")
    if n_ctrl > MAX_SEGMENTS * m:
        raise ConfigError(f"{n_ctrl // m} segments exceed the limit of {MAX_SEGMENTS}")
    if n_states > MAX_STATES * n:
        raise ConfigError(f"{n_states // n} states exceed the limit of {MAX_STATES}")
    if n_ctrl % m:
        raise ConfigError(f"controls must hold a positive multiple of {m} numbers, got {n_ctrl}")
    segments = n_ctrl // m
    expected = (segments * L + 1) * n
    if n_states != expected:
        raise ConfigError(f"states must hold ({segments}*{L}+1)*{n} = {expected} numbers, "
                          f"got {n_states}")
    controls = np.asarray(msg.controls, dtype=float).reshape(-1, m)
    states = np.asarray(msg.states, dtype=float).reshape(-1, n)
    if not (np.all(np.isfinite(states)) and np.all(np.isfinite(controls))):
        raise ConfigError("trajectory contains non-finite numbers")
    return states, controls, L


def _check_shapes(config: SystemConfig, states: np.ndarray, controls: np.ndarray, L: int) -> None:
    if controls.ndim != 2 or controls.shape[1] != config.control_dim:
        raise ConfigError(f"controls must have shape (N, {config.control_dim}), got {controls.shape}")
    want = (controls.shape[0] * int(L) + 1, config.state_dim)
    if states.shape != want:
        raise ConfigError(f"states must have shape {want}, got {states.shape}")


# ----------------------------------------------------------------- state estimate
def state_to_odometry(config: SystemConfig, state: Sequence[float],
                      uncertainty: InitialUncertainty | None = None,
                      velocity: Sequence[float] | None = None, stamp: Time | None = None,
                      frame_id: str = "map", child_frame_id: str = "base_link") -> Odometry:
    """Odometry of a state (x, y[, z], theta); covariance from ``uncertainty`` (see module doc).

    ``velocity`` is the applied control (v[, v_z], w) in the body frame.
    """
    q = np.asarray(state, dtype=float)
    if q.shape != (config.state_dim,):
        raise ConfigError(f"state must have {config.state_dim} entries, got {q.shape}")
    msg = Odometry()
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    msg.pose.pose.position.x = float(q[0])
    msg.pose.pose.position.y = float(q[1])
    msg.pose.pose.position.z = float(q[2]) if config.state_dim == 4 else 0.0
    msg.pose.pose.orientation = yaw_to_quaternion(float(q[-1]))
    if velocity is not None:
        u = np.asarray(velocity, dtype=float)
        msg.twist.twist.linear.x = float(u[0])
        if config.control_dim == 3:
            msg.twist.twist.linear.z = float(u[1])
        msg.twist.twist.angular.z = float(u[-1])
    if uncertainty is not None:
        msg.pose.covariance = pose_covariance(config, uncertainty.std, float(q[-1])).ravel().tolist()
        msg.twist.covariance = twist_covariance(config, uncertainty.disturbance_bounds).ravel().tolist()
    return msg


def transform_msg(parent: str, child: str, stamp: Time, config: SystemConfig | None = None,
                  state: Sequence[float] | None = None) -> TransformStamped:
    """The TF transform ``parent -> child``: the pose of ``child`` in ``parent`` is the state
    (x, y[, z], yaw) of ``config``'s system; without a state, the identity."""
    msg = TransformStamped()
    msg.header.frame_id = parent
    msg.header.stamp = stamp
    msg.child_frame_id = child
    msg.transform.rotation.w = 1.0
    if state is not None:
        q = np.asarray(state, dtype=float)
        msg.transform.translation.x = float(q[0])
        msg.transform.translation.y = float(q[1])
        msg.transform.translation.z = float(q[2]) if config.state_dim == 4 else 0.0
        msg.transform.rotation = yaw_to_quaternion(float(q[-1]))
    return msg


def state_from_odometry(msg: Odometry, config: SystemConfig) -> np.ndarray:
    p = msg.pose.pose.position
    yaw = quaternion_yaw(msg.pose.pose.orientation)
    vals = [p.x, p.y] + ([p.z] if config.state_dim == 4 else []) + [yaw]
    q = np.asarray(vals, dtype=float)
    if not np.all(np.isfinite(q)):
        raise ConfigError("state estimate pose is not finite")
    return q


def pose_covariance(config: SystemConfig, std: Sequence[float], yaw: float) -> np.ndarray:
    """6x6 world-frame pose covariance of the body-frame error std (x, y[, z], theta)."""
    std = np.asarray(std, dtype=float)
    if std.shape != (config.error_dim,):
        raise ConfigError(f"initial_std must have {config.error_dim} entries")
    cov = np.zeros((6, 6))
    R = body_rotation(yaw)
    cov[:2, :2] = R.T @ np.diag(std[:2] ** 2) @ R
    if config.error_dim == 4:
        cov[_Z, _Z] = std[2] ** 2
    cov[_YAW, _YAW] = std[-1] ** 2
    return cov


def twist_covariance(config: SystemConfig, bounds: Sequence[float]) -> np.ndarray:
    b = np.asarray(bounds, dtype=float)
    if b.shape != (config.disturbance_dim,):
        raise ConfigError(f"disturbance_bounds must have {config.disturbance_dim} entries")
    cov = np.zeros((6, 6))
    cov[_X, _X] = b[0] ** 2 / 3.0
    if config.disturbance_dim == 3:
        cov[_Z, _Z] = b[1] ** 2 / 3.0
    cov[_YAW, _YAW] = b[-1] ** 2 / 3.0
    return cov


def estimate_mean_error(config: SystemConfig, estimate: np.ndarray, reference_start: np.ndarray
                        ) -> np.ndarray:
    """Tracking error of the estimated state with respect to the plan's first state."""
    return TrackingSystem(config).error(np.asarray(estimate, float), np.asarray(reference_start, float))


def estimate_pose_for_mean(config: SystemConfig, mean: Sequence[float],
                           reference_start: np.ndarray) -> np.ndarray:
    """Inverse of :func:`estimate_mean_error`: the estimate whose error to the start is ``mean``."""
    if len(mean) == 0:
        return np.asarray(reference_start, dtype=float).copy()
    return TrackingSystem(config).state_from_error(np.asarray(mean, float),
                                                   np.asarray(reference_start, float))


# ----------------------------------------------------------------- risk
def _finite_or(value: float, fallback: float) -> float:
    value = float(value)
    return value if math.isfinite(value) else fallback


def risk_result_to_msg(result: RiskResult, plan_id: int = 0, stamp: Time | None = None,
                       frame_id: str = "map") -> RiskReport:
    """A RiskReport of a result. Infinite figures of an invalid result become their most
    unsafe finite value (risk and bounds 1, never 0)."""
    msg = RiskReport()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    msg.plan_id = int(plan_id)
    msg.valid = bool(result.valid)
    msg.reason = str(result.reason)
    msg.invalid_segment = -1 if result.invalid_segment is None else int(result.invalid_segment)
    msg.invalid_kind = str(result.invalid_kind)
    msg.safe = bool(result.safe)
    msg.threshold = float(result.threshold)
    msg.total_risk = _finite_or(result.total_risk, 1.0)
    msg.std_error = _finite_or(result.std_error, 1.0) if result.valid else 1.0
    msg.total_risk_upper = _finite_or(result.total_risk_upper, 1.0)
    msg.collision_probability = float(result.collision_probability) if result.valid else 1.0
    msg.collision_probability_upper = _finite_or(result.collision_probability_upper, 1.0)
    msg.confidence = float(result.confidence)
    msg.model_margin = float(result.model_margin)
    msg.excluded_mass = float(result.excluded_mass)
    msg.unknown_mass = float(result.unknown_mass)
    msg.bound = str(result.bound)
    msg.estimator = f"{result.estimator}/{result.flow}" if result.flow else str(result.estimator)
    msg.samples = int(result.samples)
    msg.samples_used = int(min(result.samples_used, 2**32 - 1))
    msg.compute_time = float(result.compute_time_s)
    msg.segments = [SegmentRiskMsg(
        index=int(s.index), risk=float(s.risk), std_error=float(s.std_error),
        risk_upper=_finite_or(s.risk_upper, 1.0), prefix_upper=_finite_or(s.prefix_upper, 1.0),
        collision_probability=float(s.collision_probability),
        collision_probability_upper=_finite_or(s.collision_probability_upper, 1.0),
        per_step=np.asarray(s.per_step, dtype=float).tolist(), safe=bool(s.safe),
        compute_time=float(s.compute_time_s)) for s in result.segments]
    return msg


def risk_result_from_msg(msg: RiskReport, threshold: float | None = None) -> RiskResult:
    """A RiskResult from a report, re-checked: a segment whose risk or bounds are not finite
    numbers >= 0 makes the result invalid. With ``threshold`` the safety flags are re-judged
    against it (on the bounds, as the estimator does)."""
    # local: torch (core.risk estimators)
    from density_planner_ros.core.risk import RiskResult, SegmentRisk
    thr = float(msg.threshold) if threshold is None else float(threshold)
    est, _, flow = msg.estimator.partition("/")
    result = RiskResult(est, flow, int(msg.samples), thr, valid=bool(msg.valid),
                        reason=str(msg.reason), compute_time_s=float(msg.compute_time),
                        confidence=float(msg.confidence), model_margin=float(msg.model_margin),
                        excluded_mass=float(msg.excluded_mass),
                        unknown_mass=float(msg.unknown_mass), std_error=float(msg.std_error),
                        total_risk_upper_value=float(msg.total_risk_upper),
                        collision_probability=float(msg.collision_probability),
                        collision_probability_upper_value=float(msg.collision_probability_upper),
                        bound=str(msg.bound), samples_used=int(msg.samples_used),
                        invalid_segment=None if msg.invalid_segment < 0 else int(msg.invalid_segment),
                        invalid_kind=str(msg.invalid_kind))
    for s in msg.segments:
        values = (float(s.risk), float(s.risk_upper), float(s.prefix_upper))
        ok = all(math.isfinite(v) and v >= 0.0 for v in values)
        risk, up, prefix = values if ok else (math.inf, math.inf, math.inf)
        result.segments.append(SegmentRisk(
            int(s.index), risk, np.asarray(s.per_step, dtype=float),
            bool(ok and (s.safe if threshold is None else prefix <= thr)),
            float(s.compute_time), std_error=float(s.std_error), risk_upper=up,
            prefix_upper=prefix, collision_probability=float(s.collision_probability),
            collision_probability_upper=float(s.collision_probability_upper)))
        if not ok and result.valid:
            result.valid = False
            result.reason = f"segment {s.index}: risk {s.risk} or its bounds are not numbers >= 0"
            result.invalid_segment, result.invalid_kind = int(s.index), "input"
    if result.valid and not (math.isfinite(result.total_risk_upper_value)
                             and result.total_risk_upper_value >= 0):
        result.valid = False
        result.reason = f"total_risk_upper {msg.total_risk_upper} is not a number >= 0"
        result.invalid_kind = "input"
    return result


def invalid_result(reason: str, threshold: float, estimator: str = "", samples: int = 0,
                   kind: str = "input") -> RiskResult:
    """An invalid result (never safe): :func:`core.risk.result.invalid_result`."""
    from density_planner_ros.core.risk.result import invalid_result as invalid  # torch
    return invalid(reason, threshold, estimator, samples, kind)


def certificate_from_msg(report: RiskReport) -> Certificate:
    """The certifying part of a RiskReport (:class:`~density_planner_ros.core.executive.certificate.
    Certificate`); a report whose fields cannot be read gives a certificate that certifies
    nothing (``malformed``), never an exception."""
    try:
        segs = tuple(SegmentBound(int(s.index), bool(s.safe), float(s.prefix_upper),
                                  float(s.risk_upper)) for s in report.segments)
        return Certificate(int(report.plan_id), bool(report.valid), bool(report.safe),
                           float(report.threshold), float(report.total_risk_upper), segs,
                           str(report.header.frame_id), stamp_to_ns(report.header.stamp),
                           str(report.reason), total_risk=float(report.total_risk))
    except (TypeError, ValueError, AttributeError, OverflowError) as exc:
        pid = getattr(report, "plan_id", 0)
        return Certificate(int(pid) if isinstance(pid, int) else 0, False, False, math.nan,
                           math.nan, (), malformed=f"{type(exc).__name__}: {exc}")


def verified_prefix(report: RiskReport, threshold: float | None = None) -> int:
    """Number of leading segments a report certifies
    (:func:`density_planner_ros.core.executive.certificate.verified_prefix`)."""
    return _cert.verified_prefix(certificate_from_msg(report), threshold)


def certificate_problem(report: RiskReport, *, plan_id: int, segments: int,
                        threshold: float, frame_id: str | None = None) -> str | None:
    """What a consumer checks before it moves (or publishes) a plan on a report
    (:func:`density_planner_ros.core.executive.certificate.certificate_problem`): None when the
    report certifies the whole plan, else a one-line reason; never raises."""
    return _cert.certificate_problem(certificate_from_msg(report), plan_id=plan_id,
                                     segments=segments, threshold=threshold,
                                     frame_id=frame_id)


# ----------------------------------------------------------------- events and status
def sim_event_to_msg(config: SystemConfig, ev: SimEventData, stamp: Time | None = None,
                     frame_id: str = "map", child_frame_id: str = "base_link") -> SimEvent:
    """A SimEvent message of an event (its estimate as the Odometry /state_estimate
    carries it, stamped like the event)."""
    msg = SimEvent()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    msg.event = EVENTS.index(ev.kind) + 1
    msg.hold_id = int(ev.hold_id)
    msg.session = int(ev.session)
    msg.plan_id = int(ev.plan_id)
    msg.from_plan = int(ev.from_plan)
    msg.planned_from = int(ev.planned_from)
    if ev.estimate is not None:
        msg.estimate_id = int(ev.estimate.id)
        msg.estimate = state_to_odometry(config, ev.estimate.state, ev.estimate.uncertainty,
                                         stamp=stamp, frame_id=frame_id,
                                         child_frame_id=child_frame_id)
    msg.segment = int(ev.segment)
    msg.segments = int(ev.segments)
    msg.plan_segments = int(ev.plan_segments)
    msg.verified_segments = int(ev.verified_segments)
    msg.executed_segments = int(ev.executed_segments)
    msg.sim_time = float(ev.sim_time)
    msg.lead_time = float(ev.lead_time)
    msg.min_clearance = _finite_or(ev.min_clearance, 1e9)
    msg.path_length = float(ev.path_length)
    msg.obstacle = int(ev.obstacle)
    pos = list(ev.position) + [0.0] * (3 - len(ev.position))
    msg.position = Point(x=float(pos[0]), y=float(pos[1]), z=float(pos[2]))
    msg.distance = float(ev.distance)
    msg.reason = " ".join(str(ev.reason).split())
    return msg


def sim_event_from_msg(msg: SimEvent, config: SystemConfig, frame_id: str | None = None
                       ) -> SimEventData:
    """The event of a SimEvent message, validated (:func:`density_planner_ros.core.executive.events.
    event_from_msg`; with ``frame_id`` the event and its estimate must be in it). Raises
    :class:`ConfigError` with a one-line reason."""
    ev = event_from_msg(msg, config)
    if frame_id is not None:
        frames = {"event": msg.header.frame_id}
        if ev.estimate is not None:
            frames["its estimate"] = msg.estimate.header.frame_id
        why = frame_problem(frames, frame_id)
        if why:
            raise ConfigError(why)
    return ev


def sim_event_to_dict(msg: SimEvent, config: SystemConfig) -> dict[str, Any] | None:
    """An event as a plain dict (:meth:`SimEventData.to_dict`); None when malformed."""
    try:
        return event_from_msg(msg, config).to_dict()
    except (ConfigError, TypeError, ValueError, AttributeError):
        return None


def run_status_to_msg(status: RunStatus, stamp: Time | None = None, frame_id: str = "map"
                      ) -> ReplanStatus:
    """A ReplanStatus message of one Algorithm 1 run (non-finite figures: their most
    unsafe finite value, as in a RiskReport)."""
    msg = ReplanStatus()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    msg.event = STATUSES.index(status.kind) + 1
    msg.plan_id = int(status.plan_id)
    msg.hold_id = int(status.hold_id)
    msg.attempt = int(status.attempt)
    msg.continues = int(status.continues)
    msg.segment = int(status.segment)
    msg.planned_from = int(status.planned_from)
    msg.used_reference = bool(status.used_reference)
    msg.initial_plan_id = int(status.initial_plan_id)
    msg.segments = int(status.segments)
    msg.feasible = bool(status.feasible)
    msg.reason = " ".join(str(status.reason).split())
    msg.initial_states = [float(v) for v in np.asarray(status.initial_states, float).ravel()]
    msg.initial_total_risk = _finite_or(status.initial_total_risk, 1.0)
    msg.initial_total_risk_upper = _finite_or(status.initial_total_risk_upper, 1.0)
    msg.initial_prefix_upper = [_finite_or(v, 1.0) for v in status.initial_prefix_upper]
    msg.first_unsafe_segment = int(status.first_unsafe_segment)
    msg.total_risk = _finite_or(status.total_risk, 1.0)
    msg.total_risk_upper = _finite_or(status.total_risk_upper, 1.0)
    msg.segment_risks = [_finite_or(v, 1.0) for v in status.segment_risks]
    msg.perturbed = [int(v) for v in status.perturbed]
    msg.nlp_calls = int(status.nlp_calls)
    msg.risk_calls = int(status.risk_calls)
    msg.run_time = float(status.run_time)
    msg.best_candidate_risk = (-1.0 if status.best_candidate_risk is None else
                               _finite_or(status.best_candidate_risk, 1.0))
    msg.mean_error = [float(v) for v in status.mean_error]
    msg.threshold = float(status.threshold)
    return msg


# ----------------------------------------------------------------- planning
def plan_result_from_response(success: bool, message: str, trajectory: ReferenceTrajectory,
                              config: SystemConfig, obstacles: Sequence[Obstacle],
                              solve_time_s: float = 0.0) -> PlanResult:
    """A PlanResult from a PlanReference response. Slack and collision-freedom are
    recomputed from the states and ``obstacles`` (no inflation)."""
    # local: casadi (nlp_planner)
    from density_planner_ros.core.planning.nlp_planner import PlanResult
    status = "solved" if success else ("infeasible" if "infeasible" in message.lower()
                                        or "unreachable" in message.lower() else "failed")
    try:
        states, controls, _ = trajectory_from_msg(trajectory, config)
    except ConfigError as exc:
        if success:
            message, status = f"{message}; malformed trajectory: {exc}", "failed"
        return PlanResult(False, status, message, np.zeros((1, config.state_dim)),
                          np.zeros((1, config.control_dim)), math.inf, solve_time_s, 0, False)
    slack = plan_slack(states, obstacles, config.position_dim)
    return PlanResult(bool(success), status, message, states, controls, slack, solve_time_s, 0,
                      bool(slack <= 1e-6))


def plan_slack(states: np.ndarray, obstacles: Sequence[Obstacle], position_dim: int) -> float:
    if not obstacles:
        return 0.0
    centers, radii = obstacle_arrays(obstacles)
    d2 = ((states[:, None, :position_dim] - centers[None]) ** 2).sum(-1)
    return float(np.maximum(radii[None] ** 2 - d2, 0.0).sum())


def min_clearance(states: np.ndarray, obstacles: Sequence[Obstacle], position_dim: int) -> float:
    if len(states) == 0:
        return math.inf
    return float(np.min(clearance(np.asarray(states)[:, :position_dim], obstacles)))


def as_float_list(values: Any) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=float).ravel()]
