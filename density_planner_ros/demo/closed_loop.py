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
import threading
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from density_planner_ros.core.model.config import ConfigError, load_system_config
from density_planner_ros.core.world.demo_worlds import default_world_path, load_world, world_path
from density_planner_ros.demo.monitor import RunRecord, watch
from density_planner_ros.demo.plots import plot_run
from density_planner_ros.demo.progress import CONTINUATION_TIME, Progress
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
             namespace: str = "", use_sim_time: bool = True,
             start_delays: Sequence[tuple[str, float]] | None = None,
             talk: bool = True) -> tuple[int, dict[str, Any]]:
    """The closed loop in separate processes, for the robot ``system`` (a name of
    config/robots/ or a robot file); returns (exit code, summary).

    ``use_sim_time`` (default true): the four nodes run on the simulator's /clock, so every
    stamp, freshness rule, timer and timeout is in simulated time and ``rate`` speeds all
    of it up; false: on the wall clock (at ``rate`` 1 the stamps then agree to within the
    simulator's tick).

    With ``bag`` the run is recorded (the mcap_recorder node, started first so it sees the
    latched scenario) into that MCAP file. ``namespace`` (``r1``): every node, the monitor
    and the recorder run in it, so several demos share one ROS domain.

    ``start_delays``: the four nodes as ``ros2 run`` by hand would start them, in this order,
    each ``delay`` s (wall) after the one before (the lifecycle manager with the
    risk_estimator); the monitor watches from the start. None: all at once.

    ``talk`` (default; not with ``quiet``): a progress line for each step of the run
    (:mod:`density_planner_ros.demo.progress`) as it happens and, when it fails, a
    diagnosis with a hint (on stderr with ``as_json``); false: the summary only.

    Long because every option is documented here, where it is taken.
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
    schedule = list(start_delays) if start_delays is not None else [(n, 0.0) for n in NODES]
    if sorted(n for n, _ in schedule) != sorted(NODES):
        raise ConfigError(f"start_delays must name each of {', '.join(NODES)} once")
    progress = None if quiet or talk is False else Progress(
        lambda line: print(line, file=sys.stderr if as_json else sys.stdout, flush=True),
        lambda: time.monotonic() - t0, world.threshold, rate=1.0 if rate is None else rate,
        continuation_time=float((extra or {}).get("replanner", {}).get(
            "continuation_time", CONTINUATION_TIME)))
    if progress is not None:
        progress.say(f"starting {', '.join(n for n, _ in schedule)} for {system} on {wfile.name} "
                     f"(ROS_DOMAIN_ID {domain}); logs in {logs}")
    try:
        if bag:
            Path(bag).unlink(missing_ok=True)
            Path(bag).parent.mkdir(parents=True, exist_ok=True)
            group.start("mcap_recorder", recorder_command(bag, namespace=namespace))
        starter = _Starter(group, overrides, namespace, use_sim_time, record, schedule)
        starter.start(background=start_delays is not None)
        reason = watch(system, record, timeout, group, domain, namespace, progress)
        starter.stop()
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
    if progress is not None and not ok:
        summary["diagnosis"] = progress.diagnosis(reason, [*NODES, LIFECYCLE_MANAGER])
    if not quiet:
        _print(summary, group, as_json)
    return (0 if ok else 1), summary


class _Starter:
    """Starts the nodes of a schedule ((name, delay before it) in order; the lifecycle
    manager with the risk_estimator), in a thread of its own when asked."""

    def __init__(self, group: ProcessGroup, overrides: Mapping[str, Mapping[str, Any]],
                 namespace: str, use_sim_time: bool, record: RunRecord,
                 schedule: Sequence[tuple[str, float]]) -> None:
        self.group, self.overrides, self.namespace = group, overrides, namespace
        self.use_sim_time, self.record, self.schedule = use_sim_time, record, schedule
        self.halt = threading.Event()
        self.thread: threading.Thread | None = None

    def start(self, background: bool) -> None:
        if background:
            self.thread = threading.Thread(target=self._run, daemon=True)
            self.thread.start()
        else:
            self._run()

    def stop(self) -> None:
        self.halt.set()
        if self.thread is not None:
            self.thread.join()

    def _run(self) -> None:
        for name, delay in self.schedule:
            if self.halt.wait(max(0.0, float(delay))):
                return
            self._start(name, node_command(name, self.overrides[name],
                                           namespace=self.namespace))
            if name == "risk_estimator":
                self._start(LIFECYCLE_MANAGER, manager_command(
                    self.namespace, use_sim_time=self.use_sim_time))

    def _start(self, name: str, cmd: Sequence[str]) -> None:
        self.record.started[name] = time.monotonic() - self.record.t0
        self.group.start(name, cmd)


def _print(summary: dict[str, Any], group: ProcessGroup, as_json: bool) -> None:
    """The summary as JSON or text; after a crash or timeout every node's log tail."""
    if as_json:
        print(json.dumps(summary, default=_json_default))
        return
    print(summary_text(summary))
    for line in summary.get("diagnosis", []):
        print(f"  diagnosis: {line}")
    print(f"  nodes stopped in {summary['shutdown_s']:.1f} s, exit codes "
          f"{summary['exit_codes']}")
    print(f"  picture: {summary['png']}; node logs: {summary['log_dir']} (ROS_DOMAIN_ID "
          f"{summary['domain_id']})")
    if summary.get("bag"):
        print(f"  recorded: {summary['bag']} (density-planner bag-eval {summary['bag']})")
    if summary["outcome"].startswith("crash") or summary["outcome"] == "timeout":
        for p in group.procs:
            print(f"--- {p.name} (exit {p.popen.returncode}) ---\n{p.tail()}", file=sys.stderr)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return str(o)

