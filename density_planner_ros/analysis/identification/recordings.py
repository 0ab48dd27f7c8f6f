"""Recorded runs as tracking errors against their timed references, as the risk check
measures them.

A **run** is one reference and the odometry while it was followed: each reference message
(a ``nav_msgs/Path`` on the plan topic or a ``ReferenceTrajectory``) starts one, which lasts
until its reference ends, the next reference arrives or the odometry stops.

* **Timing.** The reference topic's type says what it carries. A Path whose pose stamps increase says when the robot should be where: it
  is turned into the risk check's reference by
  :func:`~density_planner_ros.core.world.path_reference.reference_from_path` with those
  stamps, from its first stamp on. A Path whose stamps are all equal (as Nav2's planners
  publish) is timed by the path monitor's speed profile instead, from the path's stamp
  (or, when that is zero, the time it was recorded); the run records which
  (``timing``), and the report says so. A ReferenceTrajectory carries its own states and
  controls from its header stamp (its dt must be the robot's).
* **Frames.** Odometry in another frame than the reference is put into the reference's
  frame through the bag's ``/tf`` and ``/tf_static``: the transforms known at the run's
  start (the first ones when the run starts before any), planar.
* **Error.** Odometry poses are interpolated linearly (heading unwrapped) at the
  reference's Euler steps; the error is
  :meth:`~density_planner_ros.core.model.systems.TrackingSystem.error` (Kanayama, in the
  reference's body frame, heading wrapped), so a fit sees what a check will.
  A step without odometry within :data:`MAX_ODOM_GAP_S` on both sides ends the run.

Refusals (:class:`Refused`, one line naming the cause): a bag without odometry, without
a reference, fewer usable runs than asked, or references that do not excite the loop
(no turns, or one speed only).
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from tqdm import tqdm

from density_planner_ros.bag.reader import BagError, BagReader
from density_planner_ros.core.executive.odometry import (quaternion_yaw, relative_pose,
                                                         static_frames)
from density_planner_ros.core.model.config import ConfigError, SystemConfig
from density_planner_ros.core.model.systems import TrackingSystem
from density_planner_ros.core.world.path_reference import SpeedProfile, reference_from_path

#: Largest gap between odometry messages a run may span [s].
MAX_ODOM_GAP_S = 0.1
#: A run shorter than this many Euler steps is not used.
MIN_RUN_STEPS = 25
#: Excitation: the references must turn faster than this somewhere [rad/s] ...
MIN_TURN_RATE = 0.1
#: ... and their moving speeds (5th to 95th percentile) must spread at least this [m/s].
MIN_SPEED_SPREAD = 0.1


#: Message types a reference topic may carry.
REFERENCE_TYPES = ("nav_msgs/msg/Path", "density_planner_msgs/msg/ReferenceTrajectory")


class Refused(ConfigError):
    """The bags cannot support a fit; the message is the one-line cause."""


@dataclass(frozen=True)
class Topics:
    """Topic names of the inputs (all standard types but the package's own reference)."""

    odom: str = "/odom"
    #: the reference: nav_msgs/Path or density_planner_msgs/ReferenceTrajectory (by type)
    plan: str = "/plan"
    cmd_vel: str = "/cmd_vel"
    tf: str = "/tf"
    tf_static: str = "/tf_static"


@dataclass
class Run:
    """One run: the reference's Euler steps, the robot there, the error, the controls."""

    bag: str
    index: int                 #: reference message index within its bag
    t0_ns: int                 #: time of step 0
    dt: float
    ref_states: np.ndarray     #: (K+1, 3)
    states: np.ndarray         #: (K+1, 3) odometry in the reference's frame
    u_ref: np.ndarray          #: (K, 2) reference control of each step
    errors: np.ndarray         #: (K+1, 3)
    timing: str                #: "stamps", "speed profile" or "reference trajectory"
    commands: int = 0          #: cmd_vel messages during the run
    #: (K+1, 2) the odometry's body twist (v, omega) at each step (the measured controls)
    twist: np.ndarray | None = None
    #: (K, 2) the cmd_vel (linear.x, angular.z) in effect at each step (the last message at
    #: or before it, within MAX_ODOM_GAP_S); None when a step has none
    command: np.ndarray | None = None

    def lag_errors(self) -> np.ndarray:
        """(K+1, 5) the error followed by the measured controls minus the reference's
        (e_v, e_w), each step's against its own reference control (the last step's against
        the control of the step before it)."""
        if self.twist is None:
            raise ConfigError("the run carries no odometry twist")
        u = np.vstack([self.u_ref, self.u_ref[-1:]])
        return np.concatenate([self.errors, self.twist - u], axis=1)

    @property
    def steps(self) -> int:
        return len(self.u_ref)

    @property
    def t_end_ns(self) -> int:
        return self.t0_ns + int(round(self.steps * self.dt * 1e9))


@dataclass
class BagRecord:
    """Provenance of one bag: what was read from it."""

    path: str
    sha256: str
    topics: dict[str, str]
    start_ns: int | None
    end_ns: int | None
    runs: int = 0
    skipped: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"path": self.path, "sha256": self.sha256, "topics": self.topics,
                "start_ns": self.start_ns, "end_ns": self.end_ns, "runs": self.runs,
                "skipped": self.skipped}


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _pose(p: Any) -> tuple[float, float, float]:
    return float(p.position.x), float(p.position.y), quaternion_yaw(p.orientation)


def _odometry(reader: BagReader, topic: str
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """Times [ns] (header stamps, the record time where a stamp is zero), poses (n, 3),
    body twists (n, 2: linear x, angular z) and the frame of the odometry on ``topic``, in
    time order."""
    times, poses, twists, frame = [], [], [], ""
    for raw, msg in reader.decoded([topic]):
        t = _ns(msg.header.stamp) or raw.log_time
        times.append(t)
        poses.append(_pose(msg.pose.pose))
        twists.append((float(msg.twist.twist.linear.x), float(msg.twist.twist.angular.z)))
        frame = frame or str(msg.header.frame_id)
    t = np.asarray(times, dtype=np.int64)
    order = np.argsort(t, kind="stable")
    return (t[order], np.asarray(poses, dtype=float)[order],
            np.asarray(twists, dtype=float).reshape(-1, 2)[order], frame)


def _commands(reader: BagReader, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """Log times (n,) and (linear.x, angular.z) (n, 2) of the geometry_msgs/Twist commands
    on ``topic``, in time order (none: empty)."""
    if reader.topics.get(topic) is None or \
            reader.topics[topic].msgtype != "geometry_msgs/msg/Twist":
        return np.zeros(0, dtype=np.int64), np.zeros((0, 2))
    rows = [(raw.log_time, float(msg.linear.x), float(msg.angular.z))
            for raw, msg in reader.decoded([topic])]
    rows.sort(key=lambda r: r[0])
    return (np.asarray([r[0] for r in rows], dtype=np.int64),
            np.asarray([r[1:] for r in rows], dtype=float).reshape(-1, 2))


def _held(times: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray | None:
    """The command in effect at each of the times ``t`` (the last at or before it, as a
    base holds its cmd_vel), or None when one has none within MAX_ODOM_GAP_S."""
    if not len(times):
        return None
    k = np.searchsorted(times, t, side="right") - 1
    if np.any(k < 0) or np.any(t - times[np.maximum(k, 0)] > MAX_ODOM_GAP_S * 1e9):
        return None
    return values[k]


@dataclass
class _Reference:
    t0_ns: int
    frame: str
    states: np.ndarray
    controls: np.ndarray
    steps_per_segment: int
    timing: str


def _references(reader: BagReader, topics: Topics, config: SystemConfig,
                profile: SpeedProfile, skipped: list[str]) -> list[_Reference]:
    """The bag's references in time order (Paths and ReferenceTrajectories); one that
    cannot be turned into a reference is skipped with its reason."""
    out = []
    for raw, msg in reader.decoded([topics.plan]):
        where = f"{raw.topic} message at {raw.log_time * 1e-9:.3f} s"
        try:
            if hasattr(msg, "poses"):
                poses = np.array([_pose(p.pose) for p in msg.poses], dtype=float)
                stamps = np.array([_ns(p.header.stamp) for p in msg.poses], dtype=np.int64)
                timed = len(stamps) > 1 and not np.all(stamps == stamps[0])
                if timed:
                    t0 = int(stamps[0])
                    ref = reference_from_path(config, poses, (stamps - t0) * 1e-9, profile)
                else:
                    t0 = _ns(msg.header.stamp) or (int(stamps[0]) if len(stamps) else 0) \
                        or raw.log_time
                    ref = reference_from_path(config, poses, None, profile)
                out.append(_Reference(t0, str(msg.header.frame_id), ref.states, ref.controls,
                                      ref.steps_per_segment,
                                      "stamps" if timed else "speed profile"))
            else:
                if abs(float(msg.dt) - config.dt) > 1e-12 or int(msg.state_dim) != 3 \
                        or int(msg.control_dim) != 2:
                    raise ConfigError(f"a {msg.system} reference (dt {msg.dt:g} s, state "
                                      f"dim {msg.state_dim}) is not one of this robot's "
                                      f"(dt {config.dt:g} s, unicycle)")
                L = int(msg.steps_per_segment)
                controls = np.asarray(msg.controls, dtype=float).reshape(-1, 2)
                states = np.asarray(msg.states, dtype=float).reshape(-1, 3)
                if len(states) != len(controls) * L + 1:
                    raise ConfigError("states and controls do not match")
                out.append(_Reference(_ns(msg.header.stamp) or raw.log_time,
                                      str(msg.header.frame_id), states, controls, L,
                                      "reference trajectory"))
        except ConfigError as exc:
            skipped.append(f"{where}: {exc}")
    out.sort(key=lambda r: r.t0_ns)
    return out


def _frames_at(msgs: list[tuple[int, Any]], t_ns: int) -> dict:
    """TF frames known at ``t_ns`` of (time, TFMessage) pairs (the first transforms when
    none is that early)."""
    early = [m for t, m in msgs if t <= t_ns] or [m for _, m in msgs[:1]]
    return static_frames(early)


def _interpolate(t_odom: np.ndarray, poses: np.ndarray, t: np.ndarray) -> tuple[np.ndarray,
                                                                                 int]:
    """Poses at times ``t`` and how many leading steps are covered (odometry within
    :data:`MAX_ODOM_GAP_S` on both sides)."""
    idx = np.searchsorted(t_odom, t, side="right")
    ok = (idx > 0) & (idx < len(t_odom))
    gap = int(MAX_ODOM_GAP_S * 1e9)
    i1 = np.clip(idx, 1, len(t_odom) - 1)
    i0 = i1 - 1
    exact = t == t_odom[np.clip(idx - 1, 0, len(t_odom) - 1)]
    ok = (ok & (t_odom[i1] - t_odom[i0] <= gap)) | exact
    covered = int(np.argmin(ok)) if not ok.all() else len(t)
    heading = np.unwrap(poses[:, 2])
    tf = (t - t_odom[0]).astype(float)
    to = (t_odom - t_odom[0]).astype(float)
    out = np.stack([np.interp(tf, to, poses[:, 0]), np.interp(tf, to, poses[:, 1]),
                    np.interp(tf, to, heading)], axis=-1)
    return out, covered


def read_bag(path: str | Path, config: SystemConfig, topics: Topics = Topics(),
             profile: SpeedProfile = SpeedProfile()) -> tuple[list[Run], BagRecord]:
    """The runs of one bag and its provenance record; refuses a bag without odometry or
    without a reference."""
    try:
        reader = BagReader(path)
    except (BagError, OSError) as exc:
        raise Refused(f"{path}: not a readable MCAP bag: {exc}") from None
    types = {t: info.msgtype for t, info in reader.topics.items()}
    record = BagRecord(str(path), file_sha256(path),
                       {t: types[t] for t in (topics.odom, topics.plan, topics.cmd_vel,
                                              topics.tf, topics.tf_static)
                        if t in types},
                       reader.start_time, reader.end_time)
    if types.get(topics.odom) != "nav_msgs/msg/Odometry" or \
            not reader.topics[topics.odom].message_count:
        raise Refused(f"{path}: no odometry (no nav_msgs/msg/Odometry messages on "
                      f"{topics.odom})")
    if types.get(topics.plan) not in REFERENCE_TYPES or \
            not reader.topics[topics.plan].message_count:
        raise Refused(f"{path}: no reference (no nav_msgs/msg/Path or ReferenceTrajectory "
                      f"messages on {topics.plan})")
    t_odom, poses, twists, odom_frame = _odometry(reader, topics.odom)
    refs = _references(reader, topics, config, profile, record.skipped)
    cmd_times, cmds = _commands(reader, topics.cmd_vel)
    system = TrackingSystem(config)
    tf_msgs: list[tuple[int, Any]] | None = None   # decoded when a run needs a transform
    runs = []
    step_ns = config.dt * 1e9
    for i, ref in enumerate(refs):
        where = f"reference {i} at {ref.t0_ns * 1e-9:.3f} s"
        K = len(ref.controls) * ref.steps_per_segment
        t = ref.t0_ns + np.round(np.arange(K + 1) * step_ns).astype(np.int64)
        if i + 1 < len(refs):
            t = t[t < refs[i + 1].t0_ns]
        q, covered = _interpolate(t_odom, poses, t)
        if covered - 1 < MIN_RUN_STEPS:
            record.skipped.append(f"{where}: odometry covers {max(covered - 1, 0)} of its "
                                  f"steps, fewer than {MIN_RUN_STEPS}")
            continue
        q = q[:covered]
        if ref.frame and odom_frame and ref.frame != odom_frame:
            if tf_msgs is None:
                tf_msgs = [(raw.log_time, msg) for raw, msg in
                           reader.decoded([topics.tf, topics.tf_static])]
            pose = relative_pose(_frames_at(tf_msgs, ref.t0_ns), ref.frame, odom_frame)
            if pose is None:
                record.skipped.append(f"{where}: no transform from {odom_frame} to "
                                      f"{ref.frame} on {topics.tf} or {topics.tf_static}")
                continue
            c, s = np.cos(pose[3]), np.sin(pose[3])
            q = np.stack([pose[0] + c * q[:, 0] - s * q[:, 1],
                          pose[1] + s * q[:, 0] + c * q[:, 1], q[:, 2] + pose[3]], axis=-1)
        K = covered - 1
        ref_states = ref.states[:K + 1]
        u_ref = ref.controls[np.arange(K) // ref.steps_per_segment]
        errors = system.error(q, ref_states)
        n_cmd = int(np.count_nonzero((cmd_times >= t[0]) & (cmd_times <= t[K])))
        tf = (t[:K + 1] - t_odom[0]).astype(float)
        to = (t_odom - t_odom[0]).astype(float)
        twist = np.stack([np.interp(tf, to, twists[:, j]) for j in range(2)], axis=-1)
        runs.append(Run(str(path), i, int(t[0]), config.dt, ref_states, q, u_ref, errors,
                        ref.timing, n_cmd, twist, _held(cmd_times, cmds, t[:K])))
    record.runs = len(runs)
    return runs, record


def check_excitation(runs: Sequence[Run]) -> None:
    """Refuse references that do not excite the loop: no turns, or one speed only."""
    u = np.concatenate([r.u_ref for r in runs])
    turn = float(np.abs(u[:, 1]).max())
    if turn < MIN_TURN_RATE:
        raise Refused(f"not enough excitation: the references never turn (largest "
                      f"|omega_ref| {turn:.3f} rad/s < {MIN_TURN_RATE} rad/s)")
    moving = u[u[:, 0] > 0.05, 0]
    lo, hi = (np.percentile(moving, [5, 95]) if moving.size else (0.0, 0.0))
    if hi - lo < MIN_SPEED_SPREAD:
        raise Refused(f"not enough excitation: one speed only (v_ref {lo:.2f}..{hi:.2f} m/s "
                      f"between the 5th and 95th percentiles, a spread < "
                      f"{MIN_SPEED_SPREAD} m/s)")


def read_runs(paths: Sequence[str | Path], config: SystemConfig, topics: Topics = Topics(),
              profile: SpeedProfile = SpeedProfile(), min_runs: int = 4,
              progress: bool = False) -> tuple[list[Run], list[BagRecord]]:
    """All runs of the bags, refused (:class:`Refused`) unless there are at least
    ``min_runs`` and they excite the loop."""
    if config.kinematics != "unicycle":
        raise Refused(f"identification is for unicycle robots, not {config.kinematics} "
                      f"kinematics")
    runs: list[Run] = []
    records = []
    for p in tqdm(paths, desc="reading bags", unit="bag", disable=not progress):
        r, rec = read_bag(p, config, topics, profile)
        runs += r
        records.append(rec)
    if len(runs) < min_runs:
        skipped = [s for rec in records for s in rec.skipped]
        why = f" (first skipped: {skipped[0]})" if skipped else ""
        raise Refused(f"fewer than {min_runs} runs: {len(runs)} usable run"
                      f"{'' if len(runs) == 1 else 's'} in {len(records)} bag"
                      f"{'' if len(records) == 1 else 's'}{why}")
    check_excitation(runs)
    return runs, records
