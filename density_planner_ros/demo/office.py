"""``density-planner demo --map office``: the path monitor closing a loop on an occupancy grid.

Three processes over DDS on localhost, all on the simulator's /clock:

* ``simulator`` on the ``car_office`` world (config/worlds/car_office.yaml: the office map,
  a 0.15 m footprint; collisions are checked against the grid), executing every segment of
  a certified plan;
* ``path_monitor`` checking against the grid on ``map``, from the simulator's
  ``state_estimate`` (its covariance is the initial uncertainty);
* ``grid_navigator`` (the stand-in for a Nav2 stack): publishes the map, plans a path on
  the grid at every hold, has the monitor check it, re-plans with a clearance cost while it
  is unsafe (the repair through the doorways) and hands the certified reference and report
  to the simulator.

The monitor here reads ``sim_events``, ``grid_navigator/status`` and ``odom`` and prints
what happened: every hold's paths and verdicts, the repair, the outcome; with ``--json`` a
summary dict, and a picture of the run on the map.
"""
from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from density_planner_ros.graph.processes import ProcessGroup, default_domain_id, node_command

WORLD = "car_office"


def office_overrides(world_file: Path, world) -> dict[str, dict[str, Any]]:
    """The three nodes' parameters: one world, one clock, the monitor on the grid."""
    common = {"use_sim_time": True}
    return {"simulator": {**common, "system": "car", "world": str(world_file),
                          "execute_segments": 0, "threshold": world.threshold},
            "path_monitor": {**common, "costmap_topic": "map", "pose_topic": "state_estimate",
                             "pose_type": "odometry", "footprint_radius": world.footprint_radius,
                             "threshold": world.threshold},
            "grid_navigator": {**common, "world": str(world_file)}}


def run_office_demo(timeout: float = 120.0, domain_id: int | None = None,
                    log_dir: str | Path | None = None, png: str | Path | None = None,
                    as_json: bool = False, quiet: bool = False) -> tuple[int, dict[str, Any]]:
    """Run the office loop (module doc); returns (exit code, summary)."""
    from density_planner_ros.core.world.demo_worlds import load_world, world_path
    wfile = world_path(WORLD).resolve()
    world = load_world(wfile)
    domain = default_domain_id() if domain_id is None else int(domain_id)
    logs = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix="density_office_"))
    overrides = office_overrides(wfile, world)
    group = ProcessGroup(domain, logs)
    t0 = time.monotonic()
    try:
        for name in ("simulator", "path_monitor", "grid_navigator"):
            group.start(name, node_command(name, overrides[name]))
        seen = _watch(domain, timeout, group)
    finally:
        codes = group.stop()
    summary = _summary(seen, world, time.monotonic() - t0)
    summary.update({"exit_codes": codes, "log_dir": str(logs), "domain_id": domain,
                    "world": str(wfile)})
    out_png = Path(png) if png else Path("demo_office.png")
    try:
        summary["png"] = str(_plot(seen, world, summary, out_png))
    except Exception as exc:  # a plotting problem must not hide the result
        summary["png"], summary["png_error"] = None, f"{type(exc).__name__}: {exc}"
    if not quiet:
        print(json.dumps(summary, default=str) if as_json else _text(summary))
    ok = summary["outcome"] == "goal_reached" and summary["every_executed_plan_certified"]
    return (0 if ok else 1), summary


def _watch(domain: int, timeout: float, group: ProcessGroup) -> dict[str, Any]:
    """Spin a monitor until goal, collision, timeout or a crash."""
    os.environ.update({"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from density_planner_msgs.msg import ReplanStatus, RiskReport, SimEvent
    from density_planner_ros.core.model.config import load_system_config
    from density_planner_ros.nodes import conversions as cv
    from density_planner_ros.graph import interfaces as ifc
    from density_planner_ros.nodes.common import every_message, qos_of
    from nav_msgs.msg import Odometry

    config = load_system_config("car")
    seen: dict[str, Any] = {"events": [], "status": [], "path": [], "reports": {},
                            "reason": "timeout"}
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("office_monitor", context=context)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(node)

    def on_event(msg: SimEvent) -> None:
        ev = cv.sim_event_to_dict(msg, config)
        if ev is not None:
            seen["events"].append(ev)

    def on_status(msg: ReplanStatus) -> None:
        seen["status"].append({"hold_id": int(msg.hold_id), "feasible": bool(msg.feasible),
                               "paths": int(msg.attempt), "reason": msg.reason,
                               "first_risk_upper": float(msg.initial_total_risk_upper),
                               "executed_risk_upper": float(msg.total_risk_upper)})

    def on_report(msg: RiskReport) -> None:
        seen["reports"][int(msg.plan_id)] = (bool(msg.valid and msg.safe),
                                             float(msg.total_risk_upper))

    node.create_subscription(SimEvent, ifc.SIM_EVENTS.name, on_event,
                             every_message(qos_of(ifc.SIM_EVENTS)))
    node.create_subscription(ReplanStatus, ifc.NAVIGATOR_STATUS.name, on_status,
                             every_message(qos_of(ifc.NAVIGATOR_STATUS)))
    node.create_subscription(RiskReport, ifc.SAFE_RISK_REPORT.name, on_report,
                             every_message(qos_of(ifc.SAFE_RISK_REPORT)))
    node.create_subscription(Odometry, ifc.ODOM.name, lambda m: seen["path"].append(
        cv.state_from_odometry(m, config)), every_message(qos_of(ifc.ODOM)))
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
            if any(e["event"] in ("goal_reached", "collision") for e in seen["events"]):
                ex.spin_once(timeout_sec=0.2)
                seen["reason"] = "finished"
                break
            dead = group.dead()
            if dead:
                seen["reason"] = "crash: " + ", ".join(p.name for p in dead)
                break
    finally:
        ex.shutdown(timeout_sec=1.0)
        node.destroy_node()
        context.try_shutdown()
    return seen


def _summary(seen: dict[str, Any], world, wall: float) -> dict[str, Any]:
    ev = seen["events"]
    end = next((e for e in ev if e["event"] in ("goal_reached", "collision")), None)
    executed = [e["plan_id"] for e in ev if e["event"] == "executing"]
    status = seen["status"]
    return {
        "outcome": end["event"] if end else seen["reason"],
        "holds": len(status), "paths_checked": sum(s["paths"] for s in status),
        "repaired_holds": sum(1 for s in status if s["feasible"] and s["paths"] > 1),
        "per_hold": status, "executed_plans": executed,
        "every_executed_plan_certified": bool(executed) and all(
            seen["reports"].get(p, (False, 1.0))[0] for p in executed),
        "collision": bool(end and end["event"] == "collision"),
        "min_clearance_m": float(end.get("min_clearance", float("nan"))) if end else None,
        "path_length_m": float(end.get("path_length", 0.0)) if end else None,
        "final_goal_distance_m": (float(np.linalg.norm(seen["path"][-1][:2] - world.goal))
                                  if seen["path"] else None),
        "goal_tolerance": world.goal_tolerance, "wall_time_s": wall}


def _text(s: dict[str, Any]) -> str:
    lines = [f"office demo: {s['outcome']} in {s['wall_time_s']:.1f} s wall; "
             f"{s['paths_checked']} path(s) checked over {s['holds']} hold(s), "
             f"{s['repaired_holds']} repaired"]
    for h in s["per_hold"]:
        lines.append(f"  hold {h['hold_id']}: {h['paths']} path(s), first bound "
                     f"{h['first_risk_upper']:.3g}, executed bound {h['executed_risk_upper']:.3g}"
                     f" ({h['reason']})")
    if s["min_clearance_m"] is not None:
        certified = ("every executed plan certified" if s["every_executed_plan_certified"]
                     else "AN UNCERTIFIED PLAN RAN")
        lines.append(f"  travelled {s['path_length_m']:.2f} m, closest {s['min_clearance_m']:.3f}"
                     f" m to the walls (footprint included), {certified}")
    lines.append(f"  picture: {s.get('png')}; node logs: {s['log_dir']}")
    return "\n".join(lines)


def _plot(seen: dict[str, Any], world, summary: dict[str, Any], path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    g = world.occupancy
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.imshow(g.occupied, origin="lower", cmap="Greys", vmin=0, vmax=1.3,
              extent=[g.origin[0], g.origin[0] + g.width * g.resolution,
                      g.origin[1], g.origin[1] + g.height * g.resolution])
    if seen["path"]:
        p = np.asarray(seen["path"])
        ax.plot(p[:, 0], p[:, 1], color="tab:green", lw=2, label="robot (true state)")
    ax.plot(*world.start[:2], "bo", label="start")
    ax.add_patch(plt.Circle(world.goal, world.goal_tolerance, color="tab:orange", alpha=0.5))
    lo = np.minimum(world.start[:2], world.goal) - 1.5
    hi = np.maximum(world.start[:2], world.goal) + 1.5
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_title(f"office demo: {summary['outcome']}, {summary['repaired_holds']} repaired "
                 f"hold(s)", fontsize=10)
    ax.legend(loc="lower right", fontsize=8)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return path
