"""Reading nav_msgs/Odometry-shaped objects without ROS: heading and uncertainty.

The nodes (``nodes/conversions.py``) and the ROS-free bag evaluation
(``core/bag_eval.py``, messages decoded by mcap-ros2-support) read the same fields, so
both use these functions: a covariance the node refuses is refused offline too.
Only attribute access is used (``msg.pose.pose.orientation``, ``msg.pose.covariance``,
``msg.twist.covariance``), never a ROS type.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from density_planner_ros.core.config import ConfigError, SystemConfig
from density_planner_ros.core.uncertainty import InitialUncertainty, check_covariance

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
        if config.error_dim == 4:
            var.append(pose[Z, Z])
        var.append(pose[YAW, YAW])
        var = np.asarray(var)
        if np.any(var <= 0):
            raise ConfigError("pose covariance must be positive on x, y"
                              + (", z" if config.error_dim == 4 else "") + " and yaw")
        std = np.sqrt(var)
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
                              tuple(mean) if mean is not None else (), config.truncation_sigma)
