"""``density-planner demo --map office``: the path monitor closing a loop on an occupancy grid.

Three processes over DDS on localhost, all on the simulator's /clock:

* ``simulator`` on the ``car_office`` world (config/worlds/car_office.yaml: the office map,
  a 0.15 m footprint; collisions are checked against the grid), executing every segment of
  a certified plan;
* ``path_monitor`` checking against the grid on ``map``, from the simulator's
  ``state_estimate`` (its covariance is the initial uncertainty); a managed node, brought
  up by a ``lifecycle_manager``;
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

from density_planner_ros.graph.processes import (LIFECYCLE_MANAGER, ProcessGroup,
                                                 default_domain_id, manager_command,
                                                 node_command)
from density_planner_ros.core.model.config import ConfigError, load_system_config
from density_planner_ros.graph import interfaces as ifc
from density_planner_ros.graph.recorder_process import recorder_command

WORLD = "car_office"
#: the office loop's nodes (``-p NODE:NAME=VALUE`` may name these)
OFFICE_NODES = ("simulator", "path_monitor", "grid_navigator")
#: the managed ones among them, brought up by the loop's lifecycle_manager
OFFICE_MANAGED = ("path_monitor",)


def office_options(*, system: str = "car", scenario: str | None = None,
                   namespace: str = "", execute_segments: int | None = None,
                   use_sim_time: bool = True, estimator: str | None = None,
                   seed: int = 0, rate: float | None = None,
                   params: dict[str, dict[str, Any]] | None = None
                   ) -> dict[str, dict[str, Any]]:
    """The flags of ``density-planner demo`` as the office loop takes them: extra node
    parameters for the ones it honours (``--estimator`` the monitor's, ``--seed`` and
    ``--rate`` the simulator's, ``-p`` any of :data:`OFFICE_NODES`); a flag it cannot
    honour is refused with one line (ConfigError) naming why, never ignored."""
    if system != "car":
        raise ConfigError(f"--map office runs the car (the office world is a car world), "
                          f"not --system {system}")
    if scenario:
        raise ConfigError("--map office runs its own world (config/worlds/car_office.yaml): "
                          "drop --world/--scenario, or run the closed loop without --map")
    if namespace:
        raise ConfigError("--map office runs at the root namespace: drop --namespace")
    if execute_segments is not None:
        raise ConfigError("--map office executes each certified path whole (the navigator "
                          "re-plans at holds only): drop --execute-segments")
    if not use_sim_time:
        raise ConfigError("--map office runs on the simulator's /clock: drop "
                          "--use-sim-time false")
    out: dict[str, dict[str, Any]] = {"simulator": {"seed": int(seed)}}
    if rate is not None:
        out["simulator"]["rate"] = float(rate)
    if estimator:
        out["path_monitor"] = {"estimator": estimator}
    for node, values in (params or {}).items():
        if node not in OFFICE_NODES:
            raise ConfigError(f"--param {node}:...: the office loop runs "
                              f"{', '.join(OFFICE_NODES)}, not {node}")
        out.setdefault(node, {}).update(values)
    return out


def office_overrides(world_file: Path, world,
                     extra: dict[str, dict[str, Any]] | None = None
                     ) -> dict[str, dict[str, Any]]:
    """The three nodes' parameters: one world, one clock, the monitor on the grid, then
    ``extra`` (:func:`office_options`)."""
    common = {"use_sim_time": True}
    out = {"simulator": {**common, "system": "car", "world": str(world_file),
                         "execute_segments": 0, "threshold": world.threshold},
           "path_monitor": {**common, "costmap_topic": "map", "pose_topic": "state_estimate",
                            "pose_type": "odometry", "footprint_radius": world.footprint_radius,
                            "threshold": world.threshold},
           "grid_navigator": {**common, "world": str(world_file)}}
    for node, values in (extra or {}).items():
        out[node].update(values)
    return out


def run_office_demo(timeout: float = 120.0, domain_id: int | None = None,
                    log_dir: str | Path | None = None, png: str | Path | None = None,
                    as_json: bool = False, quiet: bool = False,
                    extra: dict[str, dict[str, Any]] | None = None,
                    bag: str | Path | None = None) -> tuple[int, dict[str, Any]]:
    """Run the office loop (module doc) with ``extra`` node parameters
    (:func:`office_options`), recording every topic into ``bag`` if given; returns
    (exit code, summary)."""
    # local: scipy (demo_worlds pulls it in; the CLI answers argument errors first)
    from density_planner_ros.core.world.demo_worlds import load_world, world_path
    wfile = world_path(WORLD).resolve()
    world = load_world(wfile)
    domain = default_domain_id() if domain_id is None else int(domain_id)
    logs = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix="density_office_"))
    overrides = office_overrides(wfile, world, extra)
    group = ProcessGroup(domain, logs)
    t0 = time.monotonic()
    try:
        if bag:
            Path(bag).unlink(missing_ok=True)
            Path(bag).parent.mkdir(parents=True, exist_ok=True)
            group.start("mcap_recorder", recorder_command(bag))
        for name in OFFICE_NODES:
            group.start(name, node_command(name, overrides[name]))
        group.start(LIFECYCLE_MANAGER, manager_command(managed=OFFICE_MANAGED,
                                                       use_sim_time=True))
        seen = _watch(domain, timeout, group)
    finally:
        codes = group.stop()
    summary = _summary(seen, world, time.monotonic() - t0)
    summary.update({"exit_codes": codes, "log_dir": str(logs), "domain_id": domain,
                    "world": str(wfile), "bag": str(bag) if bag else None})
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
    # local: rclpy and ROS message packages (the CLI answers argument errors without ROS)
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from density_planner_msgs.msg import ReferenceTrajectory, ReplanStatus, RiskReport, SimEvent
    from density_planner_ros.nodes import conversions as cv
    from density_planner_ros.nodes.common import every_message, qos_of
    from nav_msgs.msg import Odometry

    config = load_system_config("car")
    seen: dict[str, Any] = {"events": [], "status": [], "path": [], "reports": {},
                            "checked": {}, "reason": "timeout", "t0": time.monotonic()}
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("office_monitor", context=context)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(node)

    def on_event(msg: SimEvent) -> None:
        ev = cv.sim_event_to_dict(msg, config)
        if ev is not None:
            ev["wall"] = time.monotonic() - seen["t0"]
            seen["events"].append(ev)

    def on_checked_path(msg: ReferenceTrajectory) -> None:
        try:
            states = cv.trajectory_from_msg(msg, config)[0]
        except Exception:  # an unreadable path is not drawn
            return
        seen["checked"].setdefault(int(msg.plan_id), {})["states"] = states[:, :2]

    def on_path_risk(msg: RiskReport) -> None:
        seen["checked"].setdefault(int(msg.plan_id), {}).update(
            valid=bool(msg.valid), safe=bool(msg.safe), bound=float(msg.total_risk_upper))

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
    node.create_subscription(ReferenceTrajectory, ifc.PATH_REFERENCE.name, on_checked_path,
                             every_message(qos_of(ifc.PATH_REFERENCE)))
    node.create_subscription(RiskReport, ifc.PATH_RISK.name, on_path_risk,
                             every_message(qos_of(ifc.PATH_RISK)))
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
    """The closed-loop demo's summary keys (``demo.summary.summary_text`` prints them), the
    office's own beside them (``per_hold``, ``repaired_holds``, ...)."""
    ev = seen["events"]
    end = next((e for e in ev if e["event"] in ("goal_reached", "collision")), None)
    executing = [e for e in ev if e["event"] == "executing"]
    executed = [e["plan_id"] for e in executing]
    status = seen["status"]
    unverified = [p for p in executed if not seen["reports"].get(p, (False, 1.0))[0]]
    path = np.asarray(seen["path"])[:, :2] if seen["path"] else np.zeros((0, 2))
    per_plan = [{"hold_id": h["hold_id"], "continues": 0,
                 "segments": next((e.get("plan_segments") for e in executing
                                   if e.get("hold_id") == h["hold_id"]), 0),
                 "total_risk": None, "total_risk_upper": h["executed_risk_upper"],
                 "safe": True, "perturbed": [], "nlp_calls": h["paths"],
                 "risk_calls": h["paths"], "time_s": None,
                 "executed": any(e.get("hold_id") == h["hold_id"] for e in executing)}
                for h in status if h["feasible"]]
    holds = {e.get("hold_id") for e in ev if e["event"] == "holding"}
    return {
        "system": "car (office map)",
        "outcome": end["event"] if end else seen["reason"],
        "goal_reached": bool(end and end["event"] == "goal_reached"),
        "collision": bool(end and end["event"] == "collision"),
        "wall_time_s": wall, "sim_time_s": end.get("sim_time") if end else None,
        "time_to_first_plan_s": executing[0]["wall"] if executing else None,
        "plans": len(per_plan), "executed_plans": len(executed),
        "replans": max(len(executed) - 1, 0),
        "perturbation_repairs": 0, "infeasible_runs": sum(not h["feasible"] for h in status),
        "segment_boundaries": sum(1 for e in ev if e["event"] == "segment_done"),
        "continued_on_move": 0, "median_lead_time_s": None, "min_lead_time_s": None,
        "stops_after_start": len([h for h in holds if int(h or 0) > 1]),
        "every_executed_plan_verified": bool(executed) and not unverified,
        "unverified_executed": unverified, "per_plan": per_plan, "repairs": [],
        "holds": len(status), "paths_checked": sum(s["paths"] for s in status),
        "repaired_holds": sum(1 for s in status if s["feasible"] and s["paths"] > 1),
        "per_hold": status, "executed_plan_ids": executed,
        "every_executed_plan_certified": bool(executed) and not unverified,
        "min_clearance_m": float(end.get("min_clearance", float("nan"))) if end else None,
        "path_length_m": float(end.get("path_length", 0.0)) if end else 0.0,
        "final_position": path[-1].tolist() if len(path) else None,
        "goal": world.goal.tolist(),
        "final_goal_distance_m": (float(np.linalg.norm(path[-1] - world.goal))
                                  if len(path) else None),
        "goal_tolerance": world.goal_tolerance, "threshold": world.threshold}


def _text(s: dict[str, Any]) -> str:
    """The closed-loop demo's summary, then each hold's checked paths and the repair."""
    # local: ROS message packages (summary imports them)
    from density_planner_ros.demo.summary import summary_text
    lines = [summary_text(s)]
    for h in s["per_hold"]:
        repaired = (f"; the shortest path's bound {h['first_risk_upper']:.2e} > "
                    f"{s['threshold']:g}, the navigator's clearance cost repaired it"
                    if h["feasible"] and h["paths"] > 1 else "")
        lines.append(f"  hold {h['hold_id']}: {h['paths']} path(s) checked, executed bound "
                     f"{h['executed_risk_upper']:.2e}{repaired} ({h['reason']})")
    lines.append(f"  picture: {s.get('png')}; node logs: {s['log_dir']}")
    if s.get("bag"):
        lines.append(f"  recorded: {s['bag']} (density-planner bag info {s['bag']})")
    return "\n".join(lines)


def _plot(seen: dict[str, Any], world, summary: dict[str, Any], path: Path) -> Path:
    """The run on the map: walls, every path the monitor checked coloured by its risk
    bound (log scale; the unsafe ones dashed), the executed robot path, start and goal
    region, axes in metres and a legend for each element."""
    # local: matplotlib
    import matplotlib
    matplotlib.use("Agg")
    # local: matplotlib (pyplot once the Agg backend is chosen)
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    g = world.occupancy
    fig, ax = plt.subplots(figsize=(7.5, 6.5))
    ax.imshow(np.where(g.occupied, 1.0, np.nan), origin="lower", cmap="Greys", vmin=0,
              vmax=1.2, extent=[g.origin[0], g.origin[0] + g.width * g.resolution,
                                g.origin[1], g.origin[1] + g.height * g.resolution])
    thr = float(world.threshold)
    checked = [c for _, c in sorted(seen["checked"].items()) if "states" in c and "bound" in c]
    bounds = [max(c["bound"], 1e-12) for c in checked if c.get("valid")]
    norm = LogNorm(vmin=min(bounds + [thr / 10]), vmax=max(bounds + [thr * 10]))
    cmap = plt.get_cmap("RdYlGn_r")
    for c in checked:
        if not c.get("valid"):
            continue
        ax.plot(c["states"][:, 0], c["states"][:, 1], color=cmap(norm(max(c["bound"], 1e-12))),
                lw=3.5 if c["safe"] else 1.6, ls="-" if c["safe"] else "--", alpha=0.9)
    if seen["path"]:
        p = np.asarray(seen["path"])
        ax.plot(p[:, 0], p[:, 1], color="tab:blue", lw=1.3, label="robot (true state)")
    ax.plot(*world.start[:2], "ko", ms=6)
    ax.add_patch(plt.Circle(world.goal, world.goal_tolerance, color="tab:orange", alpha=0.5))
    lo = np.minimum(world.start[:2], world.goal) - 1.5
    hi = np.maximum(world.start[:2], world.goal) + 1.5
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (map frame)")
    ax.set_ylabel("y [m]")
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    bar = fig.colorbar(sm, ax=ax, shrink=0.8, pad=0.02)
    bar.set_label(f"checked path: collision risk upper bound (threshold {thr:g})")
    bar.ax.axhline(thr, color="k", lw=1.5)
    handles = [Patch(color="0.35", label="occupied cell (office map)"),
               Line2D([], [], color=cmap(0.95), ls="--", lw=1.6,
                      label="checked path, unsafe (bound > threshold)"),
               Line2D([], [], color=cmap(0.05), lw=3.5,
                      label="checked path, certified (the repair)"),
               Line2D([], [], color="tab:blue", lw=1.3, label="robot (true state, executed)"),
               Line2D([], [], color="k", marker="o", ls="", label="start"),
               Patch(color="tab:orange", alpha=0.5,
                     label=f"goal region (r = {world.goal_tolerance:g} m)")]
    ax.legend(handles=handles, loc="upper left", fontsize=7.5, framealpha=0.9)
    ax.set_title(f"office demo: {summary['outcome']}, {summary['paths_checked']} path(s) "
                 f"checked, {summary['repaired_holds']} repaired hold(s)", fontsize=10)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
