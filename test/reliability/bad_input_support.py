"""Helpers of the bad-input, property and file tests (test/reliability/test_bad_input.py,
test_property.py, test_files.py, test_risk_estimator_process.py): an in-process
risk_estimator, message builders, a test-side rclpy node for the DDS tests and
*independent* validity predicates (written from the message definitions and
config/robots/car.yaml, not from the node's own checks). ROS domains come from the run's
pool (test/ros_domains.py).
"""
from __future__ import annotations

import math
import os
from typing import Any, Sequence

import numpy as np
from ros_probe import Probe  # noqa: F401  (test/ros_probe.py, re-exported for the tests)

# config/robots/car.yaml, written out here so the predicates do not share the node's code
CAR_DT = 0.02
CAR_HORIZON = 50
CAR_U_LOW, CAR_U_HIGH = (0.0, -1.0), (2.0, 1.0)
CAR_STD = (0.1, 0.1, 0.05)
CAR_BOUNDS = (0.05, 0.05)
CAR_DIST_BOX = (0.1, 0.1)
# the widest spread the car's checks support: beyond the training box the samples are
# followed on the closed loop (docs/robots.md)
CAR_MAX_STD = (0.3, 0.3, 0.15)
CUT = 5.0                      # the initial error is a Gaussian truncated at 5 sigma
# the documented limits (README "Limits of the inputs", core/world/scenario.py)
LIMIT_OBSTACLES = 1000
LIMIT_SEGMENTS = 1000
LIMIT_STATES = 50_001
LIMIT_PAIRS = 10_000
LIMIT_COORD = 1e4


# ----------------------------------------------------------------- in-process node
class InProcessEstimator:
    """A real RiskEstimatorNode (shipped model) on the default context of this process;
    its /risk_report publisher is wrapped so the tests see what it publishes."""

    def __init__(self, domain_id: int, params: Sequence[str] = ()):
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        import rclpy
        from density_planner_ros.nodes.risk_estimator import RiskEstimatorNode
        args = ["risk_estimator"] + (["--ros-args"] + [a for p in params for a in ("-p", p)]
                                     if params else [])
        rclpy.init(args=args, domain_id=domain_id)
        self.rclpy = rclpy
        self.node = RiskEstimatorNode()
        # a managed node: configure (loads the model) and activate, as lifecycle_manager does
        from rclpy.lifecycle import TransitionCallbackReturn
        for transition in (self.node.trigger_configure, self.node.trigger_activate):
            assert transition() == TransitionCallbackReturn.SUCCESS, transition.__name__
        self.reports: list[Any] = []
        real = self.node.pub_report

        class _Tap:
            def publish(_self, msg):
                self.reports.append(msg)
                real.publish(msg)

        self.node.pub_report = _Tap()

    def request(self, request) -> Any:
        from density_planner_msgs.srv import EstimateRisk
        return self.node._on_request(request, EstimateRisk.Response()).report

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.try_shutdown()


# ----------------------------------------------------------------- messages
def car_rollout(start: Sequence[float], controls: np.ndarray, L: int) -> np.ndarray:
    """Forward-Euler unicycle, written independently of core.model.systems."""
    x, y, th = (float(v) for v in start)
    out = [(x, y, th)]
    for v, w in np.asarray(controls, dtype=float).reshape(-1, 2):
        for _ in range(L):
            x, y, th = x + CAR_DT * v * math.cos(th), y + CAR_DT * v * math.sin(th), th + CAR_DT * w
            out.append((x, y, th))
    return np.asarray(out)


def trajectory_msg(controls=((0.8, 0.1), (0.8, -0.1)), L: int = 20, start=(0.0, 0.0, 0.0),
                   plan_id: int = 7):
    """A well-formed car ReferenceTrajectory (states = the Euler rollout of the controls)."""
    from density_planner_msgs.msg import ReferenceTrajectory
    u = np.asarray(controls, dtype=float).reshape(-1, 2)
    msg = ReferenceTrajectory()
    msg.header.frame_id = "map"
    msg.plan_id = int(plan_id)
    msg.system = "car"
    msg.dt = CAR_DT
    msg.steps_per_segment = int(L)
    msg.state_dim, msg.control_dim = 3, 2
    msg.states = car_rollout(start, u, L).ravel().tolist()
    msg.controls = u.ravel().tolist()
    return msg


def obstacle_msg(x: float, y: float, r: float, z: float = 0.0):
    from density_planner_msgs.msg import Obstacle
    from geometry_msgs.msg import Point
    return Obstacle(center=Point(x=float(x), y=float(y), z=float(z)), radius=float(r))


#: one obstacle beside the default plan: a request with it is valid
GOOD_OBSTACLES = [obstacle_msg(1.0, 0.6, 0.1)]


def edited(msg, **fields):
    """``msg`` with ``fields`` set (e.g. a trajectory with a wrong ``dt``)."""
    for k, v in fields.items():
        setattr(msg, k, v)
    return msg


def trajectory_with(**fields):
    """The default trajectory_msg() with ``fields`` replaced."""
    return edited(trajectory_msg(), **fields)


def replaced(values, i, v) -> list:
    """A copy of ``values`` whose entry ``i`` is ``v``."""
    out = list(values)
    out[i] = v
    return out


def covariance(at=None) -> np.ndarray:
    """A 6x6 covariance (36 numbers): the car's default, with the entries ``at`` {(i, j): v}."""
    P = np.zeros((6, 6))
    P[0, 0] = P[1, 1] = 0.01
    P[5, 5] = 0.0025
    for (i, j), v in (at or {}).items():
        P[i, j] = v
    return P.ravel()


def pose_covariance(**at) -> np.ndarray:
    """covariance() with entries named ``pIJ``: pose_covariance(p01=0.05, p10=0.05)."""
    return covariance(at={tuple(int(c) for c in k[1:]): v for k, v in at.items()})


def odometry_msg(pose=(0.0, 0.0, 0.0), pose_cov=None, twist_cov=None, quat=None):
    """Odometry at (x, y, yaw); covariances as 36 numbers (default: the car's default
    uncertainty, body frame = world frame at yaw 0 only when yaw = 0)."""
    from nav_msgs.msg import Odometry
    x, y, yaw = pose
    msg = Odometry()
    msg.header.frame_id = "map"
    msg.pose.pose.position.x, msg.pose.pose.position.y = float(x), float(y)
    qx, qy, qz, qw = quat if quat is not None else (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    o = msg.pose.pose.orientation
    o.x, o.y, o.z, o.w = float(qx), float(qy), float(qz), float(qw)
    if pose_cov is None:
        c, s = math.cos(yaw), math.sin(yaw)
        Rt = np.array([[c, -s], [s, c]])          # body -> world
        P = np.zeros((6, 6))
        P[:2, :2] = Rt @ np.diag(np.square(CAR_STD[:2])) @ Rt.T
        P[5, 5] = CAR_STD[2] ** 2
        pose_cov = P.ravel()
    if twist_cov is None:
        T = np.zeros((6, 6))
        T[0, 0], T[5, 5] = CAR_BOUNDS[0] ** 2 / 3, CAR_BOUNDS[1] ** 2 / 3
        twist_cov = T.ravel()
    msg.pose.covariance = [float(v) for v in np.asarray(pose_cov, dtype=float).ravel()]
    msg.twist.covariance = [float(v) for v in np.asarray(twist_cov, dtype=float).ravel()]
    return msg


def request_msg(trajectory=None, obstacles=None, odometry=None):
    """An EstimateRisk request; obstacles=None: one obstacle beside the default plan."""
    from density_planner_msgs.srv import EstimateRisk
    r = EstimateRisk.Request()
    r.trajectory = trajectory if trajectory is not None else trajectory_msg()
    r.use_obstacles = True
    r.obstacles = list(obstacles) if obstacles is not None else [obstacle_msg(1.0, 1.0, 0.1)]
    if odometry is not None:
        r.use_initial_state = True
        r.initial_state = odometry
    return r


# ----------------------------------------------------------------- independent predicates
def _finite(values) -> bool:
    return all(math.isfinite(float(v)) for v in values)


def _yaw(q) -> float | None:
    n = math.sqrt(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2)
    if not (math.isfinite(n) and n > 1e-9):
        return None
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y ** 2 + q.z ** 2))


def trajectory_problem(msg, domain: bool = True) -> str | None:
    """Why a car trajectory message is invalid, None if it is valid. ``domain``: the
    controls must also lie in the network's domain (the control limits); without any
    obstacle nothing is pushed through the network and the risk is exactly 0 anyway."""
    if msg.system != "car" or msg.state_dim != 3 or msg.control_dim != 2:
        return "system/dims"
    if not (math.isfinite(msg.dt) and abs(msg.dt - CAR_DT) <= 1e-9):
        return "dt"
    L = int(msg.steps_per_segment)
    if not 1 <= L <= CAR_HORIZON:
        return "steps_per_segment"
    nc, ns = len(msg.controls), len(msg.states)
    if nc == 0 or nc % 2 or nc // 2 > LIMIT_SEGMENTS:
        return "controls length"
    N = nc // 2
    if ns != (N * L + 1) * 3 or ns // 3 > LIMIT_STATES:
        return "states length"
    if not (_finite(msg.controls) and _finite(msg.states)):
        return "non-finite"
    u = np.asarray(msg.controls, dtype=float).reshape(-1, 2)
    if np.max(np.abs(u)) > LIMIT_COORD:
        return "control magnitude"
    if domain and (np.any(u < np.asarray(CAR_U_LOW) - 1e-9)
                   or np.any(u > np.asarray(CAR_U_HIGH) + 1e-9)):
        return "controls outside the limits"
    q = np.asarray(msg.states, dtype=float).reshape(-1, 3)
    if np.max(np.abs(q[0])) > LIMIT_COORD:
        return "coordinates"
    ref = car_rollout(q[0], u, L)      # every coordinate, the heading modulo 2 pi
    d = ref - q
    d[:, 2] = (d[:, 2] + math.pi) % (2 * math.pi) - math.pi
    if not np.max(np.abs(d)) <= 1e-3:
        return "states are not the rollout"
    return None


#: README "Fail-safe behaviour": a plan must start this close to its state estimate
START_TOLERANCE, START_HEADING_TOLERANCE = 0.5, 0.5


def start_problem(odom, start) -> str | None:
    """Why a plan starting at ``start`` may not be judged from the estimate ``odom``."""
    p = odom.pose.pose.position
    yaw = _yaw(odom.pose.pose.orientation)
    if yaw is None or not _finite((p.x, p.y)):
        return "pose"
    dist = math.hypot(start[0] - p.x, start[1] - p.y)
    turn = abs((start[2] - yaw + math.pi) % (2 * math.pi) - math.pi)
    if not (dist <= START_TOLERANCE and turn <= START_HEADING_TOLERANCE):
        return "the plan does not start at the estimate"
    return None


def obstacles_problem(obstacles) -> str | None:
    if len(obstacles) > LIMIT_OBSTACLES:
        return "too many obstacles"
    for o in obstacles:          # z is ignored by the car
        if not (_finite((o.center.x, o.center.y, o.radius)) and o.radius > 0):
            return "obstacle values"
        if max(abs(o.center.x), abs(o.center.y), o.radius) > LIMIT_COORD:
            return "obstacle coordinates"
    return None


def _psd(cov: np.ndarray) -> bool:
    scale = float(np.max(np.abs(cov)))
    if scale == 0:
        return True
    c = cov / scale
    return bool(np.allclose(c, c.T, atol=1e-6) and np.min(np.linalg.eigvalsh((c + c.T) / 2)) >= -1e-9)


def uncertainty_problem(odom, start: Sequence[float] | None, domain: bool = True
                        ) -> str | None:
    """Why an initial state (pose + covariances) is unusable for a plan starting at
    ``start`` (None: the estimate is taken as the plan's start, zero mean error).
    ``domain``: the spread must also be one the car supports (its max_initial_std; any
    mean offset is followed, beyond the training box on the closed loop) and the
    disturbances inside the network's box."""
    p = odom.pose.pose.position
    yaw = _yaw(odom.pose.pose.orientation)
    if yaw is None or not _finite((p.x, p.y)):
        return "pose"
    P = np.asarray(odom.pose.covariance, dtype=float)
    T = np.asarray(odom.twist.covariance, dtype=float)
    if P.size != 36 or T.size != 36 or not (_finite(P) and _finite(T)):
        return "covariance values"
    P, T = P.reshape(6, 6), T.reshape(6, 6)
    if not (_psd(P) and _psd(T)):
        return "covariance not symmetric PSD"
    if np.all(P == 0):
        std = np.asarray(CAR_STD)
    else:
        c, s = math.cos(yaw), math.sin(yaw)
        R = np.array([[c, s], [-s, c]])            # world -> body
        B = R @ P[:2, :2] @ R.T
        var = np.array([B[0, 0], B[1, 1], P[5, 5]])
        if np.any(var <= 0):
            return "zero variance"
        std = np.sqrt(var)
    if np.all(T == 0):
        bounds = np.asarray(CAR_BOUNDS)
    else:
        bounds = np.sqrt(3 * np.maximum([T[0, 0], T[5, 5]], 0))
    if not domain:
        return None
    if np.any(std > np.asarray(CAR_MAX_STD) + 1e-6):
        return "initial spread beyond the car's max_initial_std"
    if np.any(bounds > np.asarray(CAR_DIST_BOX) + 1e-6):
        return "disturbances outside the network's box"
    return None


def request_problem(request, scenario_obstacles=None) -> str | None:
    """Why an /estimate_risk request is invalid (None: valid). ``scenario_obstacles``: the
    node's latest /scenario obstacles (None: no scenario yet)."""
    obstacles = request.obstacles if request.use_obstacles else scenario_obstacles
    if obstacles is None:
        return "no obstacles"
    return (trajectory_problem(request.trajectory, domain=bool(obstacles))
            or obstacles_problem(obstacles)
            or (uncertainty_problem(request.initial_state, request.trajectory.states[:3],
                                    domain=bool(obstacles))
                if request.use_initial_state else None))


def report_ok(report, why_invalid: str | None) -> str | None:
    """The property every report must have: None if it holds, else what is wrong."""
    if report.safe and not report.valid:
        return "safe but not valid"
    if report.safe and why_invalid:
        return f"safe=true for invalid input ({why_invalid})"
    if not report.valid and (not report.reason or "\n" in report.reason):
        return f"invalid report without a one-line reason: {report.reason!r}"
    if report.valid and report.safe and not report.total_risk <= report.threshold:
        return "safe with risk above the threshold"
    return None

