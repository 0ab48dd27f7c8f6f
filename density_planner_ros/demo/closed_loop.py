"""``density-planner demo``: the closed loop of all nodes, watched, summarised and drawn.

:func:`run_demo` starts the nodes (:mod:`density_planner_ros.graph.processes`), watches the
run on the ROS graph until goal, collision or timeout, prints a summary and writes a PNG.
"""
from __future__ import annotations

import json
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from density_planner_ros.analysis.figures import save_figure
from density_planner_ros.graph.processes import (LIFECYCLE_MANAGER, NODES, ProcessGroup,
                                                 default_domain_id, manager_command, node_command)

@dataclass
class RunRecord:
    """What the demo monitor saw on the ROS graph."""

    system: str
    events: list[dict] = field(default_factory=list)
    path: list[np.ndarray] = field(default_factory=list)        # true positions (/odom)
    plans: dict[int, np.ndarray] = field(default_factory=dict)  # /safe_trajectory states
    plan_order: list[int] = field(default_factory=list)
    reports: dict[int, dict] = field(default_factory=dict)      # /safe_risk_report
    statuses: list[dict] = field(default_factory=list)          # /replanner/status
    references: dict[int, np.ndarray] = field(default_factory=dict)
    topic_reports: list[dict] = field(default_factory=list)     # /risk_report
    first_plan_wall: float | None = None
    t0: float = field(default_factory=time.monotonic)

    def outcome(self) -> str | None:
        for ev in self.events:
            if ev.get("event") in ("goal_reached", "collision"):
                return ev["event"]
        return None


def _monitor(system: str, world, record: RunRecord, timeout: float, group: ProcessGroup,
             domain_id: int, namespace: str = "") -> str:
    """Spin a monitor node in this process until goal, collision, timeout or a crash; it
    lives in the robot's ``namespace``, so it sees that robot's topics only."""
    os.environ.update({"ROS_DOMAIN_ID": str(domain_id), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from density_planner_msgs.msg import ReferenceTrajectory, ReplanStatus, RiskReport, SimEvent
    from density_planner_ros.core.model.config import load_system_config
    from density_planner_ros.core.executive.events import status_to_dict
    from density_planner_ros.nodes import conversions as cv
    from density_planner_ros.graph import interfaces as ifc
    from density_planner_ros.nodes.common import every_message, qos_of, subscription
    from nav_msgs.msg import Odometry

    config = load_system_config(system)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node("demo_monitor", context=context,
                             namespace=ifc.normalize_namespace(namespace) or None)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)

    def on_event(msg: SimEvent) -> None:
        ev = cv.sim_event_to_dict(msg, config)
        if ev is None:
            return
        ev["wall"] = time.monotonic() - record.t0
        record.events.append(ev)

    odom: list[tuple[str, np.ndarray]] = []         # (frame, true state) as received
    tf_static: list = []

    def on_odom(msg: Odometry) -> None:
        odom.append((msg.header.frame_id, cv.state_from_odometry(msg, config)))

    def on_plan(msg: ReferenceTrajectory) -> None:
        try:
            states, _, _ = cv.trajectory_from_msg(msg, config)
        except Exception:
            return
        if msg.plan_id not in record.plans:
            record.plans[msg.plan_id] = states
            record.plan_order.append(msg.plan_id)
            if record.first_plan_wall is None:
                record.first_plan_wall = time.monotonic() - record.t0

    def on_report(msg: RiskReport) -> None:
        record.reports[msg.plan_id] = {"safe": msg.safe, "valid": msg.valid,
                                       "total_risk": msg.total_risk,
                                       "total_risk_upper": msg.total_risk_upper,
                                       "threshold": msg.threshold,
                                       "segments": len(msg.segments), "reason": msg.reason,
                                       "compute_time": msg.compute_time,
                                       "prefix_upper": [x.prefix_upper for x in msg.segments],
                                       "wall": time.monotonic() - record.t0}

    def on_topic_report(msg: RiskReport) -> None:
        record.topic_reports.append({"plan_id": msg.plan_id, "safe": msg.safe,
                                     "valid": msg.valid, "total_risk": msg.total_risk,
                                     "total_risk_upper": msg.total_risk_upper,
                                     "prefix_upper": [s.prefix_upper for s in msg.segments]})

    def on_reference(msg: ReferenceTrajectory) -> None:
        try:
            record.references[msg.plan_id] = cv.trajectory_from_msg(msg, config)[0]
        except Exception:
            pass

    def on_status(msg: ReplanStatus) -> None:
        try:
            record.statuses.append(status_to_dict(msg, config.state_dim))
        except Exception:  # a malformed status: not shown
            pass

    for iface, callback in ((ifc.SIM_EVENTS, on_event), (ifc.ODOM, on_odom),
                            (ifc.TF_STATIC, tf_static.append),
                            (ifc.SAFE_TRAJECTORY, on_plan), (ifc.SAFE_RISK_REPORT, on_report),
                            (ifc.RISK_REPORT, on_topic_report),
                            (ifc.REFERENCE_TRAJECTORY, on_reference),
                            (ifc.REPLANNER_STATUS, on_status)):
        # every message, not only the newest: a missed report leaves its plan "unverified"
        subscription(node, iface, callback, every_message(qos_of(iface)))
    reason = "timeout"
    deadline = record.t0 + timeout
    try:
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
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
    except KeyboardInterrupt:
        reason = "interrupted"
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        context.try_shutdown()
    record.path = _odom_in_map(odom, tf_static, config.state_dim)
    return reason


def _odom_in_map(odom: Sequence[tuple[str, np.ndarray]], tf_static: Sequence[Any],
                 state_dim: int) -> list[np.ndarray]:
    """The true path in the root frame of /tf_static (``map``, REP 105): /odom is in
    ``odom``; a message whose frame has no transform (e.g. /tf_static not received) is
    dropped rather than drawn in the wrong frame."""
    from density_planner_ros.core.executive.odometry import frame_pose, states_in_frame, static_frames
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


def summarize(record: RunRecord, world, reason: str, wall_s: float) -> dict[str, Any]:
    from density_planner_ros.core.world.geometry import clearance
    p = world.config.position_dim
    path = np.asarray([q[:p] for q in record.path]) if record.path else np.zeros((0, p))
    final = next((e for e in record.events if e.get("event") in ("goal_reached", "collision")),
                 None)
    length = float(final["path_length"]) if final and final.get("path_length") is not None else (
        float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1))) if len(path) > 1 else 0.0)
    min_clear = (float(np.min(clearance(path, world.obstacles))) if len(path) and world.obstacles
                 else math.inf)
    if final and final.get("min_clearance") is not None:
        min_clear = min(min_clear, float(final["min_clearance"]))
    # plans the robot ran: accepted at a hold ("executing") or on the move ("continued")
    executing = [e for e in record.events if e.get("event") in ("executing", "continued")]
    continued = [e for e in executing if e.get("event") == "continued"]
    unverified = [e["plan_id"] for e in executing
                  if not (record.reports.get(e["plan_id"], {}).get("safe")
                          and record.reports[e["plan_id"]]["total_risk"]
                          <= record.reports[e["plan_id"]]["threshold"])]
    plans = []
    repaired = []
    for i, pid in enumerate(record.plan_order):
        rep = record.reports.get(pid, {})
        st = next((s for s in record.statuses if s.get("plan_id") == pid), {})
        plan = {"plan_id": pid, "segments": int((len(record.plans[pid]) - 1)
                                                // world.steps_per_segment),
                "total_risk": rep.get("total_risk"),
                "total_risk_upper": rep.get("total_risk_upper"), "safe": rep.get("safe"),
                "perturbed": st.get("perturbed", []), "nlp_calls": st.get("nlp_calls"),
                "risk_calls": st.get("risk_calls"), "time_s": st.get("time_s"),
                "hold_id": st.get("hold_id"), "continues": st.get("continues"),
                "used_reference": st.get("used_reference"),
                # the plan Algorithm 1 started from, as first checked (before any repair)
                "risk_before": st.get("initial_total_risk"),
                "risk_upper_before": st.get("initial_total_risk_upper"),
                "prefix_upper_before": st.get("initial_prefix_upper", []),
                "unsafe_segment_before": st.get("first_unsafe_segment", -1),
                "executed": any(e["plan_id"] == pid for e in executing)}
        plans.append(plan)
        if plan["perturbed"]:
            repaired.append({"plan": i + 1, **{k: plan[k] for k in (
                "plan_id", "hold_id", "continues", "used_reference", "unsafe_segment_before",
                "risk_before", "risk_upper_before", "prefix_upper_before", "perturbed",
                "total_risk", "total_risk_upper", "nlp_calls", "risk_calls", "time_s",
                "executed")}, "prefix_upper_after": rep.get("prefix_upper", []),
                "threshold": st.get("threshold") or world.threshold})
    repairs = sum(len(p["perturbed"] or []) for p in plans)
    infeasible = sum(1 for s in record.statuses if s.get("event") == "infeasible")
    sim_time = final.get("sim_time") if final else (
        record.events[-1].get("sim_time") if record.events else None)
    holds = [e for e in record.events if e.get("event") == "holding"]
    stops = sorted({e.get("hold_id") for e in holds if int(e.get("hold_id", 0)) > 1})
    boundaries = [e for e in record.events if e.get("event") == "segment_done"]
    leads = [float(e["lead_time_s"]) for e in continued if e.get("lead_time_s") is not None]
    return {
        "system": world.system, "outcome": reason,
        "goal_reached": reason == "goal_reached", "collision": reason == "collision",
        "wall_time_s": wall_s, "sim_time_s": sim_time,
        "time_to_first_plan_s": record.first_plan_wall,
        "plans": len(plans), "replans": max(len(executing) - 1, 0),
        "executed_plans": len(executing), "perturbation_repairs": repairs,
        "repaired_plans": len(repaired), "repairs": repaired,
        "infeasible_runs": infeasible, "holds": len({e.get("hold_id") for e in holds}),
        "segment_boundaries": len(boundaries), "continued_on_move": len(continued),
        "stops_after_start": len(stops),
        "median_lead_time_s": float(np.median(leads)) if leads else None,
        "min_lead_time_s": min(leads) if leads else None,
        "every_executed_plan_verified": not unverified, "unverified_executed": unverified,
        "per_plan": plans, "path_length_m": length,
        "min_clearance_m": min_clear if math.isfinite(min_clear) else None,
        "final_position": path[-1].tolist() if len(path) else None,
        "goal": world.goal.tolist(), "goal_tolerance": world.goal_tolerance,
        "final_goal_distance_m": (float(np.linalg.norm(path[-1] - world.goal))
                                  if len(path) else None),
        "nominal_reference_reports": record.topic_reports,
    }


def summary_text(s: dict[str, Any]) -> str:
    def f(v, fmt=".3g"):
        return "n/a" if v is None else format(v, fmt)
    lines = [
        f"density-planner demo ({s['system']}): {s['outcome'].upper()}",
        f"  wall time {f(s['wall_time_s'], '.1f')} s (first verified plan after "
        f"{f(s['time_to_first_plan_s'], '.1f')} s), simulated time {f(s['sim_time_s'], '.1f')} s",
        f"  plans {s['plans']} verified, {s['executed_plans']} executed, replans {s['replans']} "
        f"(receding horizon), perturbation repairs {s['perturbation_repairs']}, "
        f"infeasible runs {s['infeasible_runs']}",
        f"  real time: {s['segment_boundaries']} segment boundaries, next plan verified "
        f"before {s['continued_on_move']} of them (lead time median "
        f"{f(s['median_lead_time_s'], '.2f')} s, min {f(s['min_lead_time_s'], '.2f')} s), "
        f"{s['stops_after_start']} stop(s) after the start",
        f"  every executed plan verified before execution: "
        f"{'yes' if s['every_executed_plan_verified'] else 'NO ' + str(s['unverified_executed'])}",
    ]
    for i, p in enumerate(s["per_plan"]):
        where = (f"hold {p['hold_id']}" if p.get("hold_id") else
                 "on the move" if p.get("continues") else "")
        before = ""
        if p.get("perturbed") and p.get("risk_upper_before") is not None:
            before = (f"; before the repair {f(p['risk_upper_before'], '.2e')} "
                      f"(segment {p['unsafe_segment_before']} unsafe)")
        lines.append(f"    plan {i + 1} ({where}): {p['segments']} segments, risk "
                     f"{f(p['total_risk'])} (bound {f(p.get('total_risk_upper'), '.2e')}"
                     f"{before}){'' if p['safe'] else ' (NOT SAFE)'}, perturbed "
                     f"{p['perturbed']}, {p['nlp_calls']} NLP + {p['risk_calls']} risk calls "
                     f"in {f(p['time_s'], '.2f')} s{'' if p['executed'] else ', not executed'}")
    for r in s.get("repairs", []):
        src = ("the NLP reference" if r.get("used_reference") else
               "the continued plan" if r.get("continues") else "the NLP plan")
        lines.append(
            f"  repair (plan {r['plan']}): {src} is unsafe from segment "
            f"{r['unsafe_segment_before']} on (risk bound {f(r['risk_upper_before'], '.2e')} > "
            f"threshold {r['threshold']:g}); Algorithm 1 perturbed segment(s) {r['perturbed']} "
            f"and re-planned the rest: bound {f(r['total_risk_upper'], '.2e')} <= "
            f"{r['threshold']:g} ({r['nlp_calls']} NLP + {r['risk_calls']} risk calls, "
            f"{f(r['time_s'], '.2f')} s){'' if r['executed'] else ', not executed'}")
    lines += [
        f"  executed path length {s['path_length_m']:.2f} m, minimum clearance "
        f"{f(s['min_clearance_m'], '.3f')} m",
        f"  final position {np.round(s['final_position'], 3).tolist() if s['final_position'] else 'n/a'}"
        f", {f(s['final_goal_distance_m'])} m from the goal (tolerance {s['goal_tolerance']:g} m)",
        f"  goal reached: {'yes' if s['goal_reached'] else 'no'}; collision: "
        f"{'YES' if s['collision'] else 'no'}",
    ]
    return "\n".join(lines)


def plot_run(record: RunRecord, world, summary: dict[str, Any], out: str | Path) -> Path:
    """The run: obstacles, goal, the nominal reference, the verified plans, the executed
    path; for each repair the plan Algorithm 1 started from with its unsafe segment and
    the repaired segments; and, beside it, the running risk bound per segment before and
    after the first repair against the threshold."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    hover = world.config.position_dim == 3
    L = world.steps_per_segment
    views = [(0, 1, "x [m]", "y [m]")] + ([(0, 2, "x [m]", "z [m]")] if hover else [])
    repairs = summary.get("repairs") or []
    fig, axes = plt.subplots(1, len(views) + (1 if repairs else 0),
                             figsize=(6.5 * (len(views) + (1 if repairs else 0)), 5),
                             squeeze=False)
    path = np.asarray(record.path) if record.path else np.zeros((0, world.config.state_dim))
    cmap = plt.get_cmap("viridis")
    status = {s.get("plan_id"): s for s in record.statuses if s.get("plan_id")}
    for ax, (a, b, la, lb) in zip(axes[0], views):
        for o in world.obstacles:
            ax.add_patch(Circle((o.center[a], o.center[b]), o.radius, color="0.35", alpha=0.6,
                                lw=0))
        ax.add_patch(Circle((world.goal[a], world.goal[b]), world.goal_tolerance, fill=False,
                            ls="--", color="tab:green", lw=1.5, label="goal region"))
        for ref in list(record.references.values())[:1]:
            ax.plot(ref[:, a], ref[:, b], color="tab:red", lw=1, ls=":",
                    label="nominal NLP reference")
        n = max(len(record.plan_order), 1)
        for i, pid in enumerate(record.plan_order):
            st = record.plans[pid]
            ax.plot(st[:, a], st[:, b], color=cmap(i / n), lw=0.9, alpha=0.8,
                    label="verified plans" if i == 0 else None)
        for k, r in enumerate(repairs):
            before = np.asarray(status.get(r["plan_id"], {}).get("initial_states") or [])
            j = r.get("unsafe_segment_before", -1)
            if before.ndim == 2 and len(before) > 1:
                ax.plot(before[:, a], before[:, b], color="tab:red", lw=1.2, ls="--",
                        label="plan before the repair" if k == 0 else None)
                if 0 <= j and (j + 1) * L < len(before):
                    seg = before[j * L:(j + 1) * L + 1]
                    ax.plot(seg[:, a], seg[:, b], color="tab:red", lw=3.5, alpha=0.8,
                            label=(f"unsafe segment (bound {r['risk_upper_before']:.1e})"
                                   if k == 0 else None))
            after = record.plans.get(r["plan_id"])
            for m, q in enumerate(r.get("perturbed") or []):
                if after is not None and (q + 1) * L < len(after):
                    seg = after[q * L:(q + 1) * L + 1]
                    ax.plot(seg[:, a], seg[:, b], color="tab:orange", lw=3.5, alpha=0.9,
                            label=(f"repaired segment(s) (bound {r['total_risk_upper']:.1e})"
                                   if k == 0 and m == 0 else None))
        if len(path):
            ax.plot(path[:, a], path[:, b], color="k", lw=2, label="executed (true robot)")
            ax.plot(path[0, a], path[0, b], "ko", ms=5)
        ax.plot(world.start[a], world.start[b], "b^", ms=8, label="start")
        ax.set_xlabel(la)
        ax.set_ylabel(lb)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    if repairs:
        ax = axes[0][-1]
        r = repairs[0]
        thr = float(r.get("threshold") or world.threshold)
        before = [float(v) for v in r.get("prefix_upper_before") or []]
        after = [float(v) for v in r.get("prefix_upper_after") or []]
        floor = thr * 1e-3
        k = np.arange(max(len(before), len(after)))
        if before:
            ax.bar(k[:len(before)] - 0.2, np.maximum(before, floor), 0.4, color="tab:red",
                   label="before the repair")
        if after:
            ax.bar(k[:len(after)] + 0.2, np.maximum(after, floor), 0.4, color="tab:orange",
                   label="after (verified)")
        ax.axhline(thr, color="k", ls="--", lw=1, label=f"threshold {thr:g}")
        ax.set_yscale("log")
        ax.set_ylim(floor / 2, max(before + after + [thr]) * 3)
        ax.set_xticks(k)
        ax.set_xlabel("segment j")
        ax.set_ylabel("upper bound of the risk of segments 0..j")
        ax.set_title(f"plan {r['plan']}: segment {r['unsafe_segment_before']} unsafe, "
                     f"perturbed {r['perturbed']}", fontsize=9)
        ax.grid(alpha=0.3, which="both", axis="y")
        ax.legend(fontsize=7)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 5), fontsize=8,
               frameon=False)
    rep_text = ""
    if repairs:
        r = repairs[0]
        rep_text = (f"; repair: risk bound {r['risk_upper_before']:.1e} -> "
                    f"{r['total_risk_upper']:.1e}")
    fig.suptitle(f"{world.system}: {summary['outcome']}, {summary['plans']} verified plans, "
                 f"min clearance {summary['min_clearance_m'] or math.inf:.2f} m, path "
                 f"{summary['path_length_m']:.2f} m{rep_text}")
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    return save_figure(fig, out)


def demo_overrides(world, world_file: str | Path, *, estimator: str | None = None,
                   seed: int = 0, execute_segments: int | None = None, rate: float | None = None,
                   extra: Mapping[str, Mapping[str, Any]] | None = None,
                   use_sim_time: bool = True, robot: str | None = None
                   ) -> dict[str, dict[str, Any]]:
    """Per-node ``-p`` overrides that make all nodes agree on the world, the robot (a
    robot file's path as ``robot``, a shipped robot's name as ``system``) and, with
    ``use_sim_time`` (the default: the simulator drives time), on the simulator's /clock."""
    common: dict[str, Any] = ({"system": world.system} if world.config.base_dir is None
                              else {"robot": str(Path(robot or "").resolve())})
    common["use_sim_time"] = bool(use_sim_time)
    out = {
        "risk_estimator": {**common, "threshold": world.threshold},
        "reference_planner": {**common, "segments": world.segments,
                              "steps_per_segment": world.steps_per_segment},
        "replanner": {**common, "segments": world.segments, "threshold": world.threshold,
                      "steps_per_segment": world.steps_per_segment},
        "simulator": {**common, "world": str(world_file), "seed": int(seed),
                      "threshold": world.threshold},
    }
    if estimator:
        out["risk_estimator"]["estimator"] = estimator
    if execute_segments is not None:
        out["simulator"]["execute_segments"] = int(execute_segments)
    if rate is not None:
        out["simulator"]["rate"] = float(rate)
    for name, values in (extra or {}).items():
        out.setdefault(name, {}).update(values)
    return out


def run_demo(system: str = "car", scenario: str | None = None, timeout: float = 120.0,
             domain_id: int | None = None, png: str | Path | None = None,
             estimator: str | None = None, seed: int = 0, execute_segments: int | None = None,
             rate: float | None = None, log_dir: str | Path | None = None,
             as_json: bool = False, extra: Mapping[str, Mapping[str, Any]] | None = None,
             quiet: bool = False, bag: str | Path | None = None,
             namespace: str = "", use_sim_time: bool = True) -> tuple[int, dict[str, Any]]:
    """The closed loop in separate processes, for the robot ``system`` (a name of
    config/robots/ or a robot file); returns (exit code, summary).

    ``use_sim_time`` (default true): the four nodes run on the simulator's /clock, so every
    stamp, freshness rule, timer and timeout is in simulated time and ``rate`` speeds all
    of it up; false: on the wall clock (at ``rate`` 1 the stamps then agree to within the
    simulator's tick).

    With ``bag`` the run is recorded (the mcap_recorder node, started first so it sees the
    latched scenario) into that MCAP file. ``namespace`` (``r1``): every node, the monitor
    and the recorder run in it, so several demos share one ROS domain.
    """
    from density_planner_ros.core.model.config import ConfigError, load_system_config
    from density_planner_ros.core.world.demo_worlds import default_world_path, load_world, world_path
    config = load_system_config(system)
    wfile = world_path(scenario) if scenario else default_world_path(system)
    world = load_world(wfile, config)
    domain = default_domain_id() if domain_id is None else int(domain_id)
    if not 0 <= domain <= 232:
        raise ConfigError(f"ROS domain id must be in 0..232, got {domain}")
    logs = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix="density_demo_"))
    overrides = demo_overrides(world, wfile.resolve(), estimator=estimator, seed=seed,
                               execute_segments=execute_segments, rate=rate, extra=extra,
                               use_sim_time=use_sim_time, robot=system)
    system = config.system                  # the robot's name (``system`` may be its file)
    record = RunRecord(system)
    t0 = time.monotonic()
    record.t0 = t0
    group = ProcessGroup(domain, logs)
    try:
        if bag:
            from density_planner_ros.graph.recorder_process import recorder_command
            Path(bag).unlink(missing_ok=True)
            Path(bag).parent.mkdir(parents=True, exist_ok=True)
            group.start("mcap_recorder", recorder_command(bag, namespace=namespace))
        for name in NODES:
            group.start(name, node_command(name, overrides[name], namespace=namespace))
        group.start(LIFECYCLE_MANAGER, manager_command(namespace, use_sim_time=use_sim_time))
        reason = _monitor(system, world, record, timeout, group, domain, namespace)
    finally:
        t_stop = time.monotonic()
        codes = group.stop()
        t_stopped = time.monotonic()
    wall = t_stop - t0
    summary = summarize(record, world, reason, wall)
    summary.update({"domain_id": domain, "namespace": namespace, "log_dir": str(logs),
                    "world": str(wfile),
                    "exit_codes": codes, "shutdown_s": t_stopped - t_stop,
                    "bag": str(bag) if bag else None})
    out_png = Path(png) if png else Path(f"demo_{system}.png")
    try:
        summary["png"] = str(plot_run(record, world, summary, out_png))
    except Exception as exc:  # a plotting problem must not hide the result
        summary["png"] = None
        summary["png_error"] = f"{type(exc).__name__}: {exc}"
    ok = summary["goal_reached"] and not summary["collision"] and \
        summary["every_executed_plan_verified"]
    if not quiet:
        if as_json:
            print(json.dumps(summary, default=_json_default))
        else:
            print(summary_text(summary))
            print(f"  nodes stopped in {summary['shutdown_s']:.1f} s, exit codes {codes}")
            print(f"  picture: {summary['png']}; node logs: {logs} (ROS_DOMAIN_ID {domain})")
            if bag:
                print(f"  recorded: {bag} (density-planner bag-eval {bag})")
            if reason.startswith("crash") or reason == "timeout":
                for p in group.procs:
                    print(f"--- {p.name} (exit {p.popen.returncode}) ---\n{p.tail()}",
                          file=sys.stderr)
    return (0 if ok else 1), summary


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return str(o)

