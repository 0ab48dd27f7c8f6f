"""Chaos: each node of the closed loop killed with SIGKILL and restarted, again and again.

    python benchmarks/chaos_restarts.py [--nodes risk_estimator ...] [--kills 10] [--seed 0]
                                        [--domain-id 155] [--out benchmarks/results]
    python benchmarks/chaos_restarts.py --table      # the table of the saved results

For each node in turn (risk_estimator, reference_planner, replanner, simulator) a closed
loop runs in real time (all four nodes and the lifecycle manager, a car world 6 m ahead
past two discs, as test/reliability/test_faults.py). ``--kills`` times: a random wait of
0-10 s while the loop moves, SIGKILL of the node's process group, a random wait of 0-10 s,
the node started again (delays from ``--seed``). Recovered: the restarted node is back --
risk_estimator active again (the lifecycle manager's work), reference_planner serving
/plan_reference, the replanner publishing plans, the simulator's new session holding -- and
the robot executes a plan published after the restart. A run that reaches the goal is
started again (the simulator restarted, not counted). Printed per node: recoveries, the
time to recover from the restart and from the kill (median, max), and every executed plan
checked against its report on /safe_risk_report (valid, safe, total risk <= the
threshold): ``unverified`` counts those that were not, ``unseen`` those whose report the
watch never received (a plan in flight when the replanner died: the simulator re-checks
every certificate itself). Results are merged into ``<out>/chaos_restarts.json`` by node,
so the nodes can be run in separate invocations (each takes a few minutes).
"""
from __future__ import annotations

import _common  # noqa: F401  (one BLAS thread before numpy loads)

import argparse
import json
import os
import signal
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml

from density_planner_ros.core.model.config import load_system_config
from density_planner_ros.core.world.demo_worlds import load_world
from density_planner_ros.demo.closed_loop import demo_overrides
from density_planner_ros.graph import interfaces as ifc
from density_planner_ros.graph.processes import NODES, ProcessGroup, manager_command, node_command

VICTIMS = ("risk_estimator", "reference_planner", "replanner", "simulator")
RECOVERY_TIMEOUT = 120.0       # a recovery not seen by then counts as a failure [s]
WORLD = {"system": "car", "start": [0.0, 0.0, 0.0], "goal": [6.0, 0.0], "goal_tolerance": 0.3,
         "segments": 8, "steps_per_segment": 50, "threshold": 1.0e-4,
         "obstacles": [{"center": [1.5, 0.75], "radius": 0.25},
                       {"center": [4.5, -0.85], "radius": 0.35}]}


class Watch:
    """The benchmark's rclpy node: events, verified plans (first seen), their reports."""

    def __init__(self, domain_id: int) -> None:
        import rclpy    # ROS only here: the module's --table needs none
        from rclpy.executors import SingleThreadedExecutor

        from density_planner_msgs.msg import ReferenceTrajectory, RiskReport, SimEvent
        from density_planner_ros.nodes import conversions as cv
        from density_planner_ros.nodes.common import EVENTS, LATCHED, every_message
        from density_planner_ros.nodes.lifecycle_manager import LifecycleClient

        self.config = load_system_config("car")
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("chaos_watch", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.events: list[tuple[float, dict]] = []
        self.plans: dict[int, float] = {}
        self.reports: dict[int, Any] = {}
        every = every_message(LATCHED)
        self.node.create_subscription(
            SimEvent, ifc.SIM_EVENTS.name,
            lambda m: self.events.append((time.monotonic(), cv.sim_event_to_dict(m, self.config)
                                          or {})), EVENTS)
        self.node.create_subscription(
            ReferenceTrajectory, ifc.SAFE_TRAJECTORY.name,
            lambda m: self.plans.setdefault(int(m.plan_id), time.monotonic()), every)
        self.node.create_subscription(
            RiskReport, ifc.SAFE_RISK_REPORT.name,
            lambda m: self.reports.__setitem__(int(m.plan_id), m), every)
        self.lifecycle = LifecycleClient(self.node, wait=lambda f, t: self.spin_until(f.done, t))

    def spin_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
            if predicate():
                return True
        return predicate()

    def executed(self, after: float = -1.0) -> list[tuple[float, dict]]:
        return [(t, e) for t, e in self.events if t > after
                and e.get("event") in ("executing", "continued")]

    def finished(self, after: float) -> bool:
        return any(t > after and e.get("event") in ("goal_reached", "collision")
                   for t, e in self.events)

    def has_service(self, name: str) -> bool:
        return any(n == name for n, _ in self.node.get_service_names_and_types())

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()


def _kill(proc) -> None:
    try:
        os.killpg(proc.popen.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.popen.wait(timeout=10)


def run_victim(victim: str, kills: int, seed: int, domain_id: int, work: Path) -> dict:
    """``kills`` SIGKILL + restarts of ``victim`` during one closed loop (module doc)."""
    wfile = work / "world.yaml"
    wfile.write_text(yaml.safe_dump(WORLD))
    world = load_world(str(wfile), load_system_config("car"))
    overrides = demo_overrides(world, str(wfile))
    commands = {name: node_command(name, overrides[name]) for name in NODES}
    group = ProcessGroup(domain_id, work / f"logs_{victim}")
    watch = Watch(domain_id)
    rng = np.random.default_rng([seed, VICTIMS.index(victim)])
    procs = {name: group.start(name, cmd) for name, cmd in commands.items()}
    group.start("lifecycle_manager", manager_command())
    since = [time.monotonic()]           # the current run's start (after a goal: a new one)
    restarts_of_sim = 0

    def restart(name: str) -> float:
        group.procs.remove(procs[name])
        procs[name] = group.start(name, commands[name])
        return time.monotonic()

    def new_run() -> None:
        """The run reached its end: the simulator started again (a new run, not counted)."""
        nonlocal restarts_of_sim
        procs["simulator"].popen.send_signal(signal.SIGINT)
        try:
            procs["simulator"].popen.wait(timeout=10)
        except Exception:  # subprocess.TimeoutExpired: it did not stop in time
            _kill(procs["simulator"])
        since[0] = restart("simulator")
        restarts_of_sim += 1

    def moving() -> bool:
        """Wait for the loop to execute a plan in the current run (a finished run is
        started again)."""
        while True:
            if not watch.spin_until(lambda: watch.finished(since[0]) or
                                    bool(watch.executed(since[0])), RECOVERY_TIMEOUT):
                return False
            if not watch.finished(since[0]):
                return True
            new_run()

    def back(t_restart: float) -> bool:
        """The restarted node serves again."""
        if victim == "risk_estimator":
            return watch.lifecycle.state(victim, 2.0) == "active"
        if victim == "reference_planner":
            return watch.has_service(watch.node.resolve_service_name(ifc.PLAN_REFERENCE.name))
        if victim == "replanner":
            return any(t > t_restart for t in watch.plans.values())
        return any(t > t_restart and e.get("event") == "holding" for t, e in watch.events)

    records: list[dict] = []
    try:
        if not moving():
            raise RuntimeError(f"the loop never started moving; see {group.log_dir}")
        for k in range(kills):
            d_kill, d_restart = (float(v) for v in rng.uniform(0.0, 10.0, 2))
            watch.spin_until(lambda: False, d_kill)
            if watch.finished(since[0]) and not moving():
                raise RuntimeError(f"the loop did not start again; see {group.log_dir}")
            t_kill = time.monotonic()
            _kill(procs[victim])
            watch.spin_until(lambda: False, d_restart)
            t_restart = restart(victim)
            if victim == "simulator":
                since[0] = t_restart
            node_back: list[float] = []

            def recovered() -> bool:
                if watch.finished(since[0]):    # the goal came first: on with a new run
                    new_run()
                if not node_back and back(t_restart):
                    node_back.append(time.monotonic())
                return bool(node_back) and any(
                    watch.plans.get(int(e.get("plan_id", 0)), -1.0) > t_restart
                    for _, e in watch.executed(t_restart))

            ok = watch.spin_until(recovered, RECOVERY_TIMEOUT)
            t_ok = time.monotonic()
            records.append({"kill": k, "kill_after_s": d_kill, "restart_after_s": d_restart,
                            "recovered": ok, "from_restart_s": t_ok - t_restart if ok else None,
                            "from_kill_s": t_ok - t_kill if ok else None,
                            "node_back_s": node_back[0] - t_restart if node_back else None})
            print(f"  {victim} kill {k + 1}/{kills}: " + (
                f"recovered {t_ok - t_restart:.1f} s after the restart" if ok else
                f"NOT recovered within {RECOVERY_TIMEOUT:g} s"), flush=True)
            if not ok:
                break
            if watch.finished(since[0]) and not moving():
                raise RuntimeError(f"the loop did not start again; see {group.log_dir}")
        watch.spin_until(lambda: False, 2.0)       # the last reports arrive
    finally:
        executed = sorted({int(e["plan_id"]) for _, e in watch.executed()})
        threshold = float(world.threshold)
        unseen = [p for p in executed if p not in watch.reports]
        unverified = [p for p in executed if p in watch.reports and not (
            watch.reports[p].valid and watch.reports[p].safe
            and watch.reports[p].total_risk <= threshold)]
        watch.close()
        group.stop()
    done = [r for r in records if r["recovered"]]
    return {"node": victim, "kills": kills, "recovered": len(done), "records": records,
            "executed_plans": len(executed), "unverified": len(unverified),
            "unseen_reports": len(unseen), "runs_restarted_after_goal": restarts_of_sim,
            "seed": seed}


def _stats(values: list[float]) -> str:
    return f"{statistics.median(values):5.1f} {max(values):5.1f}" if values else "    -     -"


def table(results: dict[str, dict]) -> str:
    lines = ["node               recovered  from restart [s]  from kill [s]  executed  "
             "unverified  unseen",
             "                              median   max     median   max    plans",
             "-" * 92]
    for name in VICTIMS:
        r = results.get(name)
        if r is None:
            continue
        done = [x for x in r["records"] if x["recovered"]]
        lines.append(f"{name:<18} {r['recovered']:>3}/{r['kills']:<3}     "
                     f"{_stats([x['from_restart_s'] for x in done])}      "
                     f"{_stats([x['from_kill_s'] for x in done])}   {r['executed_plans']:>5}"
                     f"  {r['unverified']:>10}  {r['unseen_reports']:>6}")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nodes", nargs="+", choices=VICTIMS, default=list(VICTIMS))
    ap.add_argument("--kills", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--domain-id", type=int, default=155)
    ap.add_argument("--out", default="benchmarks/results")
    ap.add_argument("--table", action="store_true", help="print the saved results only")
    args = ap.parse_args()
    out = Path(args.out) / "chaos_restarts.json"
    results = json.loads(out.read_text()) if out.exists() else {}
    if not args.table:
        for victim in args.nodes:
            work = Path(tempfile.mkdtemp(prefix=f"chaos_{victim}_"))   # kept: the logs
            print(f"{victim}: {args.kills} kills (logs in {work})", flush=True)
            results[victim] = run_victim(victim, args.kills, args.seed, args.domain_id, work)
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(json.dumps(results, indent=1))
    print(table(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
