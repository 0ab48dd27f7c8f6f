"""Reading nav_msgs/Odometry-shaped objects without ROS: heading, uncertainty and frames.

The nodes (``nodes/conversions.py``) and the ROS-free bag evaluation
(``analysis/bag_eval/reading.py``, messages decoded by mcap-ros2-support) read the same
fields, so both use these functions: a covariance the node refuses is refused offline too.
Only attribute access is used (``msg.pose.pose.orientation``, ``msg.pose.covariance``,
``msg.twist.covariance``), never a ROS type. The frame helpers put ``/odom`` (frame
``odom``) into ``map`` through a bag's or the graph's ``/tf_static`` (REP 105).
"""
from __future__ import annotations

import math
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from density_planner_ros.core.model.config import ConfigError, SystemConfig
from density_planner_ros.core.model.uncertainty import InitialUncertainty, check_covariance

#: indices of x, y, z and yaw in the 6x6 pose / twist covariances (REP 103 order)
X, Y, Z, YAW = 0, 1, 2, 5


def quaternion_yaw(q: Any) -> float:
    """Yaw of a quaternion (x, y, z, w attributes); a zero or non-finite one is refused."""
    n = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
    if not (math.isfinite(n) and n > 1e-9):
        raise ConfigError("orientation quaternion must be finite and non-zero")
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def body_rotation(theta: float) -> np.ndarray:
    """R(theta) of docs/design.md: body error e_xy = R (p_ref - p), world = R^T body."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, s], [-s, c]])


def odometry_uncertainty(msg: Any, config: SystemConfig,
                         mean: Sequence[float] | None = None) -> InitialUncertainty:
    """The InitialUncertainty an Odometry's covariances describe: body-frame error std from
    the world-frame pose covariance, disturbance bounds from the twist covariance (variance
    b^2/3); all-zero covariances mean the config defaults."""
    yaw = quaternion_yaw(msg.pose.pose.orientation)
    pose = np.asarray(msg.pose.covariance, dtype=float)
    twist = np.asarray(msg.twist.covariance, dtype=float)
    if pose.size != 36 or twist.size != 36:
        raise ConfigError("covariances must have 36 entries")
    if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(twist))):
        raise ConfigError("state estimate covariance is not finite")
    pose, twist = pose.reshape(6, 6), twist.reshape(6, 6)
    check_covariance("pose", pose)
    check_covariance("twist", twist)
    if np.all(pose == 0):
        std = np.asarray(config.initial_std, dtype=float)
    else:
        R = body_rotation(yaw)
        body = R @ pose[:2, :2] @ R.T
        var = [body[0, 0], body[1, 1]]
        if config.state_dim == 4:
            var.append(pose[Z, Z])
        var.append(pose[YAW, YAW])
        var = np.asarray(var)
        if np.any(var <= 0):
            raise ConfigError("pose covariance must be positive on x, y"
                              + (", z" if config.state_dim == 4 else "") + " and yaw")
        # the pose's spread; a controller's own state (an actuator lag's) keeps its default
        std = np.asarray(config.initial_std_of([float(v) for v in np.sqrt(var)]))
    if np.all(twist == 0):
        bounds = np.asarray(config.disturbance_bounds, dtype=float)
    else:
        var = [twist[X, X]] + ([twist[Z, Z]] if config.disturbance_dim == 3 else []) \
            + [twist[YAW, YAW]]
        var = np.asarray(var)
        if np.any(var < 0):
            raise ConfigError("twist covariance must be >= 0 on its diagonal")
        bounds = np.sqrt(3.0 * var)
    return InitialUncertainty(tuple(float(v) for v in std), tuple(float(v) for v in bounds),
                              tuple(mean) if mean is not None else (), config.truncation_sigma,
                              config.disturbance_model)


# ----------------------------------------------------------------- frames (TF, planar)
def static_frames(tf_messages: Iterable[Any]) -> dict[str, tuple[str, np.ndarray]]:
    """child frame -> (parent frame, pose (x, y, z, yaw) of the child in the parent) from
    tf2_msgs/TFMessage-shaped objects (e.g. a bag's ``/tf_static``); a later message
    replaces an earlier transform of the same child, as tf2 does."""
    out: dict[str, tuple[str, np.ndarray]] = {}
    for msg in tf_messages:
        for t in msg.transforms:
            v = t.transform.translation
            out[str(t.child_frame_id)] = (str(t.header.frame_id), np.array(
                [v.x, v.y, v.z, quaternion_yaw(t.transform.rotation)], dtype=float))
    return out


def frame_pose(frames: Mapping[str, tuple[str, np.ndarray]], target: str,
               source: str) -> np.ndarray | None:
    """Pose (x, y, z, yaw) of frame ``source`` in frame ``target`` by walking ``frames``
    (:func:`static_frames`) from ``source`` up to ``target``; None when ``target`` is not
    an ancestor. Planar: every transform a yaw rotation and a translation (this package's
    frames are; roll and pitch would be dropped)."""
    pose = np.zeros(4)
    frame, seen = source, set()
    while frame != target:
        if frame in seen or frame not in frames:
            return None
        seen.add(frame)
        parent, p = frames[frame]
        pose = compose(p, pose)
        frame = parent
    return pose


def relative_pose(frames: Mapping[str, tuple[str, np.ndarray]], target: str,
                  source: str) -> np.ndarray | None:
    """Pose (x, y, z, yaw) of frame ``source`` in frame ``target`` when both hang in one
    tree of ``frames`` (either may be the other's ancestor, or they share one, as a path
    in ``map`` and a local costmap in ``odom`` do under ``map``); None when they are not
    connected. Planar, like :func:`frame_pose`."""
    direct = frame_pose(frames, target, source)
    if direct is not None:
        return direct
    chain, frame = [target], target
    while frame in frames and len(chain) <= len(frames):
        frame = frames[frame][0]
        chain.append(frame)
    for root in chain[1:]:
        src = frame_pose(frames, root, source)
        if src is not None:
            return compose(invert(frame_pose(frames, root, target)), src)
    return None


def invert(a: np.ndarray) -> np.ndarray:
    """The planar pose inverse: ``compose(invert(a), a)`` is the identity."""
    c, s = math.cos(a[3]), math.sin(a[3])
    return np.array([-(c * a[0] + s * a[1]), s * a[0] - c * a[1], -a[2], -a[3]])


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Planar pose ``b`` (x, y, z, yaw) given in frame ``a``, expressed in ``a``'s parent."""
    c, s = math.cos(a[3]), math.sin(a[3])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2],
                     a[3] + b[3]])


def states_in_frame(states: np.ndarray, pose: np.ndarray, state_dim: int) -> np.ndarray:
    """States (x, y[, z], yaw) given in a frame whose pose in the target frame is ``pose``
    (:func:`frame_pose`), expressed in the target frame (yaw wrapped to [-pi, pi))."""
    q = np.asarray(states, dtype=float).reshape(-1, state_dim)
    c, s = math.cos(pose[3]), math.sin(pose[3])
    out = q.copy()
    out[:, 0] = pose[0] + c * q[:, 0] - s * q[:, 1]
    out[:, 1] = pose[1] + s * q[:, 0] + c * q[:, 1]
    if state_dim == 4:
        out[:, 2] = q[:, 2] + pose[2]
    out[:, -1] = (q[:, -1] + pose[3] + math.pi) % (2 * math.pi) - math.pi
    return out
