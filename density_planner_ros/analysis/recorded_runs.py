"""Recorded runs of a robot: simulate it along random seeded references and write each run
as a rosbag2 MCAP file with the standard topics a real robot's recording has.

What a run is (``density-planner record-runs``):

* **Reference.** A random path through free space (no obstacles): piecewise-constant
  reference controls, each held for 1 to 3 segments of ``horizon`` Euler steps, speeds
  uniform in ``[speed_low, speed_high] x`` the speed limit and turn rates uniform within
  ``turn_fraction x`` the turn-rate limits, so the runs turn both ways at several speeds
  (what the identification needs to see). The reference starts at a random pose in the
  ``map`` frame.
* **Robot.** The robot's closed loop (any robot file's :class:`TrackingSystem`: the
  paper's car, the pure pursuit with actuator lag, an identified loop) in the world frame with forward Euler at the robot's ``dt``, from an
  initial error drawn from the robot's truncated Gaussian initial uncertainty and a
  constant disturbance drawn uniformly within its disturbance bounds: the true system of
  the rest of the package.
* **Topics.** ``/plan`` (nav_msgs/Path in ``map``, one pose per Euler step, each stamped
  with the time the robot should be there; with ``equal_stamps`` all poses carry the
  path's stamp, as Nav2's planners publish), ``/reference_trajectory`` (the package's
  ReferenceTrajectory of the same reference: its exact controls), ``/odom`` (nav_msgs/Odometry in ``odom``,
  child ``base_link``, pose and the body twist it moved with at every step), ``/cmd_vel``
  (geometry_msgs/Twist, the controller's command: before the actuator lag of a robot
  with one) and ``/tf`` (``map -> odom``, a fixed
  random offset per run published once a second, and ``odom -> base_link`` at every step).
  The offset makes a reader go through TF to compare odometry with the plan.

Messages are encoded from the schema texts with mcap-ros2-support (no ROS runtime) and
written with :class:`BagWriter`; a run's file also carries, as a ``run`` metadata record,
the values drawn (seed, initial error, disturbance), so a test can check a fit against
what the recording did.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from density_planner_ros.bag.writer import BagWriter
from density_planner_ros.core.model.systems import TrackingSystem, wrap_angle
from density_planner_ros.core.model.uncertainty import InitialUncertainty

#: Recording epoch of run 0 [s]; run i starts ``RUN_SPACING`` s after run i - 1.
EPOCH_S = 1_760_000_000
RUN_SPACING_S = 1000
#: Rate of the ``map -> odom`` transform on /tf [steps between messages].
MAP_ODOM_EVERY_S = 1.0


@dataclass(frozen=True)
class RunSettings:
    """How the random references of :func:`record_runs` are drawn (module doc)."""

    duration_s: float = 20.0
    speed_low: float = 0.15        #: fraction of the speed limit
    speed_high: float = 0.6
    turn_fraction: float = 0.8     #: fraction of the turn-rate limits
    equal_stamps: bool = False     #: /plan poses all stamped with the path's time (Nav2)
    map_offset_m: float = 5.0      #: largest |x|, |y| of the map -> odom offset
    #: the kinematic initial error's std in the robot's initial std (its actuator state's
    #: stays): above 1 the runs hold more of the large-error transients a check's rare
    #: events come from, as runs started off the plan on purpose would
    initial_spread: float = 1.0

    def __post_init__(self) -> None:
        if not (self.duration_s > 0 and math.isfinite(self.duration_s)):
            raise ValueError(f"run duration must be > 0 s, got {self.duration_s!r}")
        if not 0 <= self.speed_low <= self.speed_high <= 1:
            raise ValueError("speed fractions must satisfy 0 <= speed_low <= speed_high <= 1")
        if not 0 <= self.turn_fraction <= 1:
            raise ValueError("turn_fraction must be in [0, 1]")
        if not (self.initial_spread > 0 and math.isfinite(self.initial_spread)):
            raise ValueError(f"initial spread must be > 0, got {self.initial_spread!r}")


@dataclass
class SimulatedRun:
    """One run: reference and robot states at every step, commands, what was drawn."""

    t0_ns: int
    ref_states: np.ndarray     #: (K+1, 3) in map
    controls: np.ndarray       #: (N, 2) per segment
    states: np.ndarray         #: (K+1, 3) robot in map
    commands: np.ndarray       #: (K, 2) controller output (v, omega)
    map_odom: np.ndarray       #: (3,) pose of odom in map (x, y, yaw)
    drawn: dict[str, Any]


def random_controls(rng: np.random.Generator, low: np.ndarray, high: np.ndarray,
                    segments: int, settings: RunSettings) -> np.ndarray:
    """Piecewise-constant reference controls, each held 1 to 3 segments (module doc)."""
    out = np.empty((segments, 2))
    k = 0
    while k < segments:
        hold = int(rng.integers(1, 4))
        v = high[0] * rng.uniform(settings.speed_low, settings.speed_high)
        w = rng.uniform(settings.turn_fraction * low[1], settings.turn_fraction * high[1])
        out[k:k + hold] = (max(v, low[0]), w)
        k += hold
    return out


def simulate_run(system: TrackingSystem, rng: np.random.Generator, settings: RunSettings,
                 t0_ns: int) -> SimulatedRun:
    """Draw a reference, an initial error and a disturbance; roll the closed loop."""
    cfg = system.config
    L = cfg.horizon
    segments = max(1, math.ceil(settings.duration_s / (L * system.dt) - 1e-9))
    controls = random_controls(rng, np.asarray(cfg.control_low, float),
                               np.asarray(cfg.control_high, float), segments, settings)
    start = np.array([rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(-math.pi, math.pi)])
    ref = system.reference_rollout(start, controls, L)
    unc = InitialUncertainty.from_config(cfg)
    if settings.initial_spread != 1.0:
        n = system.n
        unc = replace(unc, std=tuple(v * (settings.initial_spread if i < n else 1.0)
                                     for i, v in enumerate(unc.std)))
    e0, d = (a[0] for a in unc.sample(1, rng))
    q = system.state_from_error(e0, ref[0])
    c = system.controller_state(e0, controls[0])
    states = np.empty_like(ref)
    commands = np.empty((len(ref) - 1, system.m))
    states[0] = q
    for k in range(len(ref) - 1):
        u_ref = controls[k // L]
        # what the controller commands: a lagged controller's command before its lag
        commands[k] = (system.controller(q, ref[k], u_ref, d) if c is None
                       else system.command(system.error(q, ref[k]), u_ref))
        q, c, _ = system.closed_loop_step(q, c, ref[k], u_ref, d)
        states[k + 1] = q
    states[:, -1] = wrap_angle(states[:, -1])
    off = settings.map_offset_m
    map_odom = np.array([rng.uniform(-off, off), rng.uniform(-off, off),
                         rng.uniform(-math.pi, math.pi)])
    drawn = {"initial_error": e0.tolist(), "disturbance": d.tolist(),
             "map_odom": map_odom.tolist(), "reference_controls": controls.tolist()}
    return SimulatedRun(t0_ns, ref, controls, states, commands, map_odom, drawn)


# --------------------------------------------------------------------- message fields
def _stamp(ns: int) -> dict[str, int]:
    return {"sec": int(ns // 1_000_000_000), "nanosec": int(ns % 1_000_000_000)}


def _quaternion(yaw: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}


def _pose(x: float, y: float, yaw: float) -> dict[str, Any]:
    return {"position": {"x": float(x), "y": float(y), "z": 0.0},
            "orientation": _quaternion(float(yaw))}


def _transform(parent: str, child: str, pose: np.ndarray, ns: int) -> dict[str, Any]:
    return {"header": {"stamp": _stamp(ns), "frame_id": parent}, "child_frame_id": child,
            "transform": {"translation": {"x": float(pose[0]), "y": float(pose[1]), "z": 0.0},
                          "rotation": _quaternion(float(pose[2]))}}


def in_frame(states: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Planar states given in a frame whose pose in the target frame is ``pose`` (x, y, yaw),
    expressed in the target frame."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    out = np.empty_like(states)
    out[:, 0] = pose[0] + c * states[:, 0] - s * states[:, 1]
    out[:, 1] = pose[1] + s * states[:, 0] + c * states[:, 1]
    out[:, 2] = wrap_angle(states[:, 2] + pose[2])
    return out


def write_run(path: str | Path, run: SimulatedRun, dt: float, steps_per_segment: int,
              settings: RunSettings,
              topics: dict[str, str] | None = None) -> Path:
    """Write one run as a rosbag2 MCAP file (module doc)."""
    t = {"plan": "/plan", "reference": "/reference_trajectory", "odom": "/odom",
         "cmd_vel": "/cmd_vel", "tf": "/tf"} | (topics or {})
    step_ns = int(round(dt * 1e9))
    times = run.t0_ns + step_ns * np.arange(len(run.ref_states))
    c, s = math.cos(run.map_odom[2]), math.sin(run.map_odom[2])
    inv = np.array([-(c * run.map_odom[0] + s * run.map_odom[1]),
                    s * run.map_odom[0] - c * run.map_odom[1], -run.map_odom[2]])
    odom_states = in_frame(run.states, inv)
    # body-frame twist of each step: the motion into the next state (a lagged robot's is
    # not its command)
    step = np.diff(run.states, axis=0)
    heading = run.states[:-1, 2]
    twist = np.column_stack([(np.cos(heading) * step[:, 0] + np.sin(heading) * step[:, 1]) / dt,
                             wrap_angle(step[:, 2]) / dt])
    twist = np.vstack([twist, twist[-1:]])
    path = Path(path)
    with BagWriter(path, overwrite=True) as w:
        stamps = (np.full(len(times), run.t0_ns) if settings.equal_stamps else times)
        w.write_fields(t["plan"], "nav_msgs/msg/Path", {
            "header": {"stamp": _stamp(run.t0_ns), "frame_id": "map"},
            "poses": [{"header": {"stamp": _stamp(int(st)), "frame_id": "map"},
                       "pose": _pose(*q)} for st, q in zip(stamps, run.ref_states)]},
            run.t0_ns)
        w.write_fields(t["reference"], "density_planner_msgs/msg/ReferenceTrajectory", {
            "header": {"stamp": _stamp(run.t0_ns), "frame_id": "map"}, "plan_id": 1,
            "system": "car", "dt": float(dt), "steps_per_segment": int(steps_per_segment),
            "state_dim": 3, "control_dim": 2,
            "states": run.ref_states.ravel().tolist(),
            "controls": run.controls.ravel().tolist()}, run.t0_ns)
        every = max(1, int(round(MAP_ODOM_EVERY_S / dt)))
        for k, ns in enumerate(times):
            ns = int(ns)
            tf = [_transform("odom", "base_link", odom_states[k], ns)]
            if k % every == 0:
                tf.insert(0, _transform("map", "odom", run.map_odom, ns))
            w.write_fields(t["tf"], "tf2_msgs/msg/TFMessage", {"transforms": tf}, ns)
            w.write_fields(t["odom"], "nav_msgs/msg/Odometry", {
                "header": {"stamp": _stamp(ns), "frame_id": "odom"},
                "child_frame_id": "base_link",
                "pose": {"pose": _pose(*odom_states[k]), "covariance": [0.0] * 36},
                "twist": {"twist": {"linear": {"x": float(twist[k, 0]), "y": 0.0, "z": 0.0},
                                    "angular": {"x": 0.0, "y": 0.0, "z": float(twist[k, 1])}},
                          "covariance": [0.0] * 36}}, ns)
            if k < len(run.commands):
                w.write_fields(t["cmd_vel"], "geometry_msgs/msg/Twist", {
                    "linear": {"x": float(run.commands[k, 0]), "y": 0.0, "z": 0.0},
                    "angular": {"x": 0.0, "y": 0.0, "z": float(run.commands[k, 1])}}, ns)
        w.add_metadata("run", {"drawn": json.dumps(run.drawn)})
    return path


def record_runs(system: TrackingSystem, runs: int, out_dir: str | Path, seed: int,
                settings: RunSettings = RunSettings(), progress: bool = True) -> list[Path]:
    """Simulate and write ``runs`` runs (``run_000.mcap``, ...) into ``out_dir``, seeded:
    run i draws from ``default_rng([seed, i])``, so a run does not depend on how many
    others were recorded."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for i in tqdm(range(runs), desc="recording runs", unit="run", disable=not progress):
        rng = np.random.default_rng([seed, i])
        run = simulate_run(system, rng, settings,
                           (EPOCH_S + i * RUN_SPACING_S) * 1_000_000_000)
        run.drawn["seed"] = [seed, i]
        files.append(write_run(out / f"run_{i:03d}.mcap", run, system.dt,
                               system.config.horizon, settings))
    return files
