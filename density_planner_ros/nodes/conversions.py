"""Message <-> core conversions, testable without spinning ROS (messages are plain objects).

Conventions (documented in the README):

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
Array lengths are checked against the documented limits of :mod:`core.scenario`
(``MAX_SEGMENTS`` segments, ``MAX_STATES`` state rows, ``MAX_OBSTACLES`` obstacles) before
any array of that size is built, and covariances must be symmetric positive semi-definite.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from density_planner_ros.core.config import ConfigError, SystemConfig
from density_planner_ros.core.geometry import Obstacle, clearance, obstacle_arrays
# heading and uncertainty of an Odometry: shared with the ROS-free bag evaluation
from density_planner_ros.core.odometry import YAW as _YAW, X as _X, Z as _Z
from density_planner_ros.core.odometry import body_rotation, quaternion_yaw
from density_planner_ros.core.odometry import odometry_uncertainty as uncertainty_from_odometry  # noqa: F401
from density_planner_ros.core.scenario import MAX_OBSTACLES, MAX_SEGMENTS, MAX_STATES
from density_planner_ros.core.systems import TrackingSystem, wrap_angle
from density_planner_ros.core.uncertainty import InitialUncertainty
from density_planner_ros.core.world import World, build_world

if TYPE_CHECKING:  # imported where used: core.risk pulls in torch, nlp_planner casadi
    from density_planner_ros.core.nlp_planner import PlanResult
    from density_planner_ros.core.risk import RiskResult

# ROS messages are plain Python classes: building them needs no running ROS context.
from builtin_interfaces.msg import Time  # noqa: E402
from density_planner_msgs.msg import Obstacle as ObstacleMsg  # noqa: E402
from density_planner_msgs.msg import ReferenceTrajectory, RiskReport, Scenario  # noqa: E402
from density_planner_msgs.msg import SegmentRisk as SegmentRiskMsg  # noqa: E402
from geometry_msgs.msg import Point, Quaternion  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402


# ----------------------------------------------------------------- time
def stamp_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def stamp_problem(what: str, stamp: Time, now_ns: int, max_age: float,
                  future_tolerance: float, received_ns: int | None = None) -> str | None:
    """The freshness rule (README "Fail-safe behaviour"): a message stamped more than
    ``max_age`` s before ``now_ns`` is stale (a clock that was never set, 1970, is 1.7e9 s
    old), one stamped more than ``future_tolerance`` s after it is from the future (the
    allowance is for clock skew between machines). A zero stamp means "unstamped" (the ROS
    convention): such a message is as old as its arrival ``received_ns`` (None: it arrived
    now). None when fresh, else a one-line reason."""
    ns = stamp_to_ns(stamp)
    if ns == 0:
        if received_ns is None:
            return None
        age = (now_ns - int(received_ns)) * 1e-9
        if age > max_age:
            return (f"{what} is unstamped and arrived {age:.3g} s ago (max_age {max_age:g} s)")
        return None
    age = (now_ns - ns) * 1e-9
    if age > max_age:
        return f"{what} is stale: stamped {age:.3g} s ago (max_age {max_age:g} s)"
    if -age > future_tolerance:
        return (f"{what} is stamped {-age:.3g} s in the future (future_tolerance "
                f"{future_tolerance:g} s)")
    return None


def frame_problem(frames: dict[str, str], frame_id: str) -> str | None:
    """Every input of one check must be in the node's ``frame_id``; an empty frame_id is
    taken to be ``frame_id``. None when they agree, else a one-line reason."""
    wrong = [f"{name} in {frame!r}" for name, frame in frames.items()
             if (frame or frame_id) != frame_id]
    if not wrong:
        return None
    return f"frame mismatch: {', '.join(wrong)}, this node works in {frame_id!r} (frame_id)"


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


# ----------------------------------------------------------------- trajectories
def trajectory_to_msg(config: SystemConfig, states: np.ndarray, controls: np.ndarray,
                      steps_per_segment: int, plan_id: int = 0, stamp: Time | None = None,
                      frame_id: str = "map") -> ReferenceTrajectory:
    states = np.asarray(states, dtype=float)
    controls = np.atleast_2d(np.asarray(controls, dtype=float))
    _check_shapes(config, states, controls, steps_per_segment)
    msg = ReferenceTrajectory()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    msg.plan_id = int(plan_id)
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


def noisy_estimate(config: SystemConfig, true_state: np.ndarray, uncertainty: InitialUncertainty,
                   rng: np.random.Generator) -> np.ndarray:
    """An estimate x_hat of ``true_state`` whose tracking error error(true, x_hat) is a draw of
    ``uncertainty``'s error distribution: planning from x_hat with that uncertainty is exact."""
    e, _ = uncertainty.sample(1, rng)
    q = np.asarray(true_state, dtype=float)
    th = q[-1]
    c, s = math.cos(th), math.sin(th)
    est = q.copy()
    est[0] = q[0] + c * e[0, 0] - s * e[0, 1]
    est[1] = q[1] + s * e[0, 0] + c * e[0, 1]
    if config.state_dim == 4:
        est[2] = q[2] + e[0, 2]
    est[-1] = wrap_angle(th + e[0, -1])
    return est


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


def invalid_result(reason: str, threshold: float, estimator: str = "", samples: int = 0
                   ) -> RiskResult:
    from density_planner_ros.core.risk import RiskResult
    return RiskResult(estimator, "", samples, threshold, valid=False, reason=reason,
                      invalid_kind="input")


def verified_prefix(report: RiskReport, threshold: float | None = None) -> int:
    """Number of leading segments a report certifies (0 for an invalid report): in order,
    flagged safe, and the bound of their running risk, recomputed here from the report's own
    numbers, at most its threshold (a consumer re-checks the certificate, never trusts the
    flag alone). With ``threshold`` (the consumer's own) the bound must meet the smaller of
    the two."""
    if not report.valid:
        return 0
    thr = float(report.threshold)
    if not (math.isfinite(thr) and 0.0 <= thr <= 1.0):
        return 0
    if threshold is not None:
        thr = min(thr, float(threshold))
    n = 0
    for i, s in enumerate(report.segments):
        up = float(s.prefix_upper)
        if s.index != i or not s.safe or not (math.isfinite(up) and 0.0 <= up <= thr):
            break
        n += 1
    return n


def certificate_problem(report: RiskReport, *, plan_id: int, segments: int,
                        threshold: float, frame_id: str | None = None) -> str | None:
    """What a consumer checks before it moves (or publishes) a plan on a report: the report
    is for this plan (``plan_id``) and lists exactly its ``segments``, is valid and safe, its
    total bound and every running total (``prefix_upper``, in order) are at most the smaller
    of its threshold and the consumer's ``threshold``, and it is in ``frame_id`` (empty =
    that frame). None when the report certifies the whole plan, else a one-line reason;
    never raises on a malformed report."""
    try:
        if int(report.plan_id) != int(plan_id):
            return f"the report is for plan {report.plan_id}, not plan {plan_id}"
        n = len(report.segments)
        if n != int(segments):
            return f"the report lists {n} segments, the plan has {segments}"
        if not report.valid:
            return f"the report is invalid: {' '.join(str(report.reason).split())[:200]}"
        if not report.safe:
            return "the report is not safe"
        if frame_id is not None:
            why = frame_problem({"report": report.header.frame_id}, frame_id)
            if why:
                return why
        thr = min(float(report.threshold), float(threshold))
        total = float(report.total_risk_upper)
        if not (math.isfinite(thr) and 0.0 <= thr <= 1.0):
            return f"the report's threshold {report.threshold} is not in [0, 1]"
        if not (math.isfinite(total) and 0.0 <= total <= thr):
            return f"total_risk_upper {total:.3g} exceeds the threshold {thr:g}"
        k = verified_prefix(report, threshold)
        if k != n:
            s = report.segments[k]
            return (f"segment {k} is not certified (index {s.index}, safe {bool(s.safe)}, "
                    f"prefix_upper {float(s.prefix_upper):.3g}, threshold {thr:g})")
    except (TypeError, ValueError, AttributeError, IndexError) as exc:
        return f"malformed report: {type(exc).__name__}: {exc}"
    return None


# ----------------------------------------------------------------- planning
def plan_result_from_response(success: bool, message: str, trajectory: ReferenceTrajectory,
                              config: SystemConfig, obstacles: Sequence[Obstacle],
                              solve_time_s: float = 0.0) -> PlanResult:
    """A PlanResult from a PlanReference response. Slack and collision-freedom are
    recomputed from the states and ``obstacles`` (no inflation)."""
    from density_planner_ros.core.nlp_planner import PlanResult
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
