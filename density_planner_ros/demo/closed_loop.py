"""``density-planner demo``: the closed loop of all nodes, watched, summarised and drawn.

:func:`run_demo` starts the nodes (:mod:`density_planner_ros.graph.processes`), watches the
run on the ROS graph until goal, collision or timeout (:mod:`.monitor`), prints a summary
(:mod:`.summary`) and writes a PNG (:mod:`.plots`).
"""
from __future__ import annotations

import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from density_planner_ros.core.model.config import ConfigError, load_system_config
from density_planner_ros.core.world.demo_worlds import default_world_path, load_world, world_path
from density_planner_ros.demo.monitor import RunRecord, watch
from density_planner_ros.demo.plots import plot_run
from density_planner_ros.demo.summary import summarize, summary_text
from density_planner_ros.graph.processes import (LIFECYCLE_MANAGER, NODES, ProcessGroup,
                                                 default_domain_id, manager_command, node_command)
from density_planner_ros.graph.recorder_process import recorder_command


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
            Path(bag).unlink(missing_ok=True)
            Path(bag).parent.mkdir(parents=True, exist_ok=True)
            group.start("mcap_recorder", recorder_command(bag, namespace=namespace))
        for name in NODES:
            group.start(name, node_command(name, overrides[name], namespace=namespace))
        group.start(LIFECYCLE_MANAGER, manager_command(namespace, use_sim_time=use_sim_time))
        reason = watch(system, record, timeout, group, domain, namespace)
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

