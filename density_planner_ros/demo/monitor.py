"""The demo's monitor: an rclpy node in this process that records what the run publishes
(events, odometry, verified plans and their reports, Algorithm 1's status) until goal,
collision, timeout or a crashed node."""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from density_planner_ros.core.executive.events import status_to_dict
from density_planner_ros.core.executive.odometry import frame_pose, states_in_frame, static_frames
from density_planner_ros.core.model.config import SystemConfig, load_system_config
from density_planner_ros.graph import interfaces as ifc
from density_planner_ros.demo.progress import Progress
from density_planner_ros.graph.processes import ProcessGroup
from density_planner_ros.nodes import conversions as cv


@dataclass
class RunRecord:
    """What the demo monitor saw on the ROS graph."""

    system: str
    events: list[dict] = field(default_factory=list)
    path: list[np.ndarray] = field(default_factory=list)        # true positions (/odom)
    plans: dict[int, np.ndarray] = field(default_factory=dict)  # /safe_trajectory states
    plan_controls: dict[int, np.ndarray] = field(default_factory=dict)  # ... and controls
    plan_order: list[int] = field(default_factory=list)
    reports: dict[int, dict] = field(default_factory=dict)      # /safe_risk_report
    statuses: list[dict] = field(default_factory=list)          # /replanner/status
    references: dict[int, np.ndarray] = field(default_factory=dict)
    topic_reports: list[dict] = field(default_factory=list)     # /risk_report
    first_plan_wall: float | None = None
    started: dict[str, float] = field(default_factory=dict)     # node -> wall s started
    t0: float = field(default_factory=time.monotonic)

    def outcome(self) -> str | None:
        for ev in self.events:
            if ev.get("event") in ("goal_reached", "collision"):
                return ev["event"]
        return None


def _report_dict(msg: Any) -> dict[str, Any]:
    return {"safe": msg.safe, "valid": msg.valid, "total_risk": msg.total_risk,
            "total_risk_upper": msg.total_risk_upper, "threshold": msg.threshold,
            "segments": len(msg.segments), "reason": msg.reason,
            "compute_time": msg.compute_time,
            "prefix_upper": [x.prefix_upper for x in msg.segments],
            "risk_upper": [x.risk_upper for x in msg.segments]}


class _Callbacks:
    """The monitor's subscriptions: each message into the :class:`RunRecord` (odometry and
    /tf_static kept as received, put into the map frame at the end)."""

    def __init__(self, record: RunRecord, config: SystemConfig,
                 progress: Progress | None = None, namespace: str = ""):
        self.record = record
        self.namespace = ifc.normalize_namespace(namespace).strip("/")
        self.config = config
        self.progress = progress
        self.odom: list[tuple[str, np.ndarray]] = []     # (frame, true state) as received
        self.tf_static: list = []

    def wall(self) -> float:
        return time.monotonic() - self.record.t0

    def on_event(self, msg: Any) -> None:
        ev = cv.sim_event_to_dict(msg, self.config)
        if ev is None:
            return
        ev["wall"] = self.wall()
        self.record.events.append(ev)
        if self.progress is not None:
            self.progress.on_event(ev)

    def on_odom(self, msg: Any) -> None:
        self.odom.append((msg.header.frame_id, cv.state_from_odometry(msg, self.config)))

    def on_plan(self, msg: Any) -> None:
        try:
            states, controls, _ = cv.trajectory_from_msg(msg, self.config)
        except Exception:
            return
        rec = self.record
        if msg.plan_id not in rec.plans:
            rec.plans[msg.plan_id] = states
            rec.plan_controls[msg.plan_id] = controls
            rec.plan_order.append(msg.plan_id)
            if rec.first_plan_wall is None:
                rec.first_plan_wall = self.wall()

    def on_report(self, msg: Any) -> None:
        self.record.reports[msg.plan_id] = {**_report_dict(msg), "wall": self.wall()}
        if self.progress is not None:
            self.progress.on_check_time(float(msg.compute_time))

    def on_topic_report(self, msg: Any) -> None:
        self.record.topic_reports.append({
            "plan_id": msg.plan_id, "safe": msg.safe, "valid": msg.valid,
            "total_risk": msg.total_risk, "total_risk_upper": msg.total_risk_upper,
            "prefix_upper": [s.prefix_upper for s in msg.segments]})
        if self.progress is not None and msg.valid:
            self.progress.on_check_time(float(msg.compute_time))

    def on_reference(self, msg: Any) -> None:
        try:
            self.record.references[msg.plan_id] = cv.trajectory_from_msg(msg, self.config)[0]
        except Exception:
            pass

    def on_status(self, msg: Any) -> None:
        try:
            st = status_to_dict(msg, self.config.state_dim)
        except Exception:  # a malformed status: not shown
            return
        self.record.statuses.append(st)
        if self.progress is not None:
            self.progress.on_status(st)

    def on_clock(self, msg: Any) -> None:
        if self.progress is not None:
            self.progress.on_clock(msg.clock.sec + msg.clock.nanosec * 1e-9)

    def on_diagnostics(self, msg: Any) -> None:
        """The robot's nodes' /diagnostics (``"<namespace>/<node>: <title>"``) to ``progress``:
        what the waiting lines say (the replanner's job, the checks answered)."""
        if self.progress is None:
            return
        for status in msg.status:
            where = status.name.split(":", 1)[0]
            ns, _, node = where.rpartition("/")
            if ns == self.namespace:
                self.progress.on_diagnostics(node, {kv.key: kv.value for kv in status.values})

    def subscriptions(self) -> tuple[tuple[ifc.Interface, Any], ...]:
        return ((ifc.SIM_EVENTS, self.on_event), (ifc.ODOM, self.on_odom),
                (ifc.TF_STATIC, self.tf_static.append),
                (ifc.SAFE_TRAJECTORY, self.on_plan), (ifc.SAFE_RISK_REPORT, self.on_report),
                (ifc.RISK_REPORT, self.on_topic_report),
                (ifc.REFERENCE_TRAJECTORY, self.on_reference),
                (ifc.REPLANNER_STATUS, self.on_status), (ifc.CLOCK, self.on_clock),
                (ifc.DIAGNOSTICS, self.on_diagnostics))


def _spin(executor: Any, record: RunRecord, timeout: float, group: ProcessGroup,
          node: Any = None, progress: Progress | None = None) -> str:
    """Spin until goal, collision, timeout or a dead node; then drain what is in flight.
    Every 0.5 s ``progress`` is told the node names on the graph (and may say what the run
    waits for)."""
    reason = "timeout"
    deadline = record.t0 + timeout
    next_names = 0.0
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.1)
        if progress is not None and time.monotonic() >= next_names:
            next_names = time.monotonic() + 0.5
            progress.on_nodes(node.get_node_names(), dict(record.started))
            progress.tick(list(record.started))
        out = record.outcome()
        if out:
            reason = out
            break
        dead = group.dead()
        if dead:
            reason = "crash: " + ", ".join(f"{p.name} exited with {p.popen.returncode}"
                                           for p in dead)
            break
    # drain what is in flight (final odometry, last reports)
    t_end = time.monotonic() + 0.3
    while time.monotonic() < t_end:
        executor.spin_once(timeout_sec=0.05)
    return reason


def watch(system: str, record: RunRecord, timeout: float, group: ProcessGroup,
          domain_id: int, namespace: str = "", progress: Progress | None = None) -> str:
    """Spin a monitor node in this process until goal, collision, timeout or a crash; it
    lives in the robot's ``namespace``, so it sees that robot's topics only; ``progress``
    is told what it sees (nodes on the graph, events, runs, /clock, check times). Returns
    the reason the run ended."""
    os.environ.update({"ROS_DOMAIN_ID": str(domain_id), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
    # local: rclpy (the monitor module is usable without ROS)
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from density_planner_ros.nodes.common import every_message, qos_of, subscription
    config = load_system_config(system)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node("demo_monitor", context=context,
                             namespace=ifc.normalize_namespace(namespace) or None)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    callbacks = _Callbacks(record, config, progress, namespace)
    for iface, callback in callbacks.subscriptions():
        # every message, not only the newest: a missed report leaves its plan "unverified"
        # (/clock: only its pace matters; /diagnostics: only the latest values)
        subscription(node, iface, callback, qos_of(iface) if iface in (ifc.CLOCK, ifc.DIAGNOSTICS)
                     else every_message(qos_of(iface)))
    try:
        reason = _spin(executor, record, timeout, group, node, progress)
    except KeyboardInterrupt:
        reason = "interrupted"
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        context.try_shutdown()
    record.path = odom_in_map(callbacks.odom, callbacks.tf_static, config.state_dim)
    return reason


def odom_in_map(odom: Sequence[tuple[str, np.ndarray]], tf_static: Sequence[Any],
                state_dim: int) -> list[np.ndarray]:
    """The true path in the root frame of /tf_static (``map``, REP 105): /odom is in
    ``odom``; a message whose frame has no transform (e.g. /tf_static not received) is
    dropped rather than drawn in the wrong frame."""
    frames = static_frames(tf_static)
    out = []
    for frame, q in odom:
        root = frame
        while root in frames:
            root = frames[root][0]
        pose = frame_pose(frames, root, frame)
        if pose is not None:
            out.append(states_in_frame(q, pose, state_dim)[0])
    return out
