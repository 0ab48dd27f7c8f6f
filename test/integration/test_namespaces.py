"""Two robots in one ROS domain, told apart by namespace only: ``density-planner demo
--namespace r1`` (the car, recorded) and ``--namespace r2`` (the hovercraft) at the same
time, real processes over DDS. Each reaches its goal with every executed plan verified,
and each namespace's topics carry only its own system and plan ids (a car plan on /r2 or a
shared plan id would be cross-talk)."""
from __future__ import annotations

import json
import subprocess
import sys
import time

from density_planner_msgs.msg import ReferenceTrajectory, RiskReport, Scenario
from density_planner_ros.bag.reader import BagReader
from density_planner_ros.analysis.bag_eval import evaluate_bag
from density_planner_ros.graph import interfaces as ifc
from density_planner_ros.nodes.common import qos_of
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import QoSProfile

ROBOTS = {"r1": "car", "r2": "hovercraft"}
#: each demo's own limit (about 40 s each on an idle machine; two at once on a loaded one
#: take several times that), and the test's wait for both to exit
DEMO_TIMEOUT_S, WAIT_S = 300, 420


def _demo(ns: str, system: str, domain_id: int, tmp_path, bag: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "density_planner_ros.cli", "demo", "--system", system,
           "--namespace", ns, "--timeout", str(DEMO_TIMEOUT_S), "--domain-id", str(domain_id),
           "--png", str(tmp_path / f"{ns}.png"), "--log-dir", str(tmp_path / f"logs_{ns}"),
           "--bag", bag, "--json"]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_two_namespaced_robots_share_a_domain_without_cross_talk(domain_id, probe, tmp_path):
    seen: dict[str, list[tuple[str, str, int]]] = {ns: [] for ns in ROBOTS}
    statuses: set[str] = set()

    def deep(iface):
        q = qos_of(iface)
        return QoSProfile(depth=100, history=q.history, reliability=q.reliability,
                          durability=q.durability)

    for ns in ROBOTS:
        for iface, cls in ((ifc.SCENARIO, Scenario), (ifc.SAFE_TRAJECTORY, ReferenceTrajectory),
                           (ifc.REFERENCE_TRAJECTORY, ReferenceTrajectory),
                           (ifc.SAFE_RISK_REPORT, RiskReport)):
            def on(msg, ns=ns, topic=iface.name):
                seen[ns].append((topic, getattr(msg, "system", ""),
                                 int(getattr(msg, "plan_id", 0))))
            probe.node.create_subscription(cls, iface.resolved(ns), on, deep(iface))
    probe.node.create_subscription(
        DiagnosticArray, ifc.DIAGNOSTICS.name,
        lambda m: statuses.update(s.name for s in m.status), qos_of(ifc.DIAGNOSTICS))

    bag = tmp_path / "r1.mcap"
    procs = {ns: _demo(ns, system, domain_id, tmp_path, str(bag) if ns == "r1" else "none")
             for ns, system in ROBOTS.items()}
    out: dict[str, tuple[str, str]] = {}
    try:
        deadline = time.monotonic() + WAIT_S
        while len(out) < len(procs) and time.monotonic() < deadline:
            probe.spin_for(0.2)
            for ns, p in procs.items():
                if ns not in out and p.poll() is not None:
                    out[ns] = p.communicate()
        assert len(out) == len(procs), f"demos still running: {set(procs) - set(out)}"
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.communicate()
    for ns, system in ROBOTS.items():
        text, err = out[ns]
        lines = [ln for ln in text.splitlines() if ln.startswith("{")]
        assert lines, f"{ns}: no JSON summary (exit {procs[ns].returncode}):\n{err[-3000:]}"
        s = json.loads(lines[-1])
        assert procs[ns].returncode == 0, (ns, s.get("outcome"), s.get("unverified_executed"),
                                           err[-3000:])
        assert s["namespace"] == ns and s["system"] == system
        assert s["goal_reached"] and not s["collision"] and s["every_executed_plan_verified"]
        # everything the probe saw in this namespace is this robot's
        assert {sysname for _, sysname, _ in seen[ns] if sysname} == {system}, seen[ns][:5]
        mine = {pid for topic, _, pid in seen[ns] if topic == ifc.SAFE_TRAJECTORY.name}
        assert {p["plan_id"] for p in s["per_plan"]} <= mine
        assert all(code == 0 for code in s["exit_codes"].values()), s["exit_codes"]
    plan_ids = {ns: {pid for _, _, pid in seen[ns] if pid} for ns in ROBOTS}
    assert plan_ids["r1"] and plan_ids["r2"] and not plan_ids["r1"] & plan_ids["r2"]
    # one global /diagnostics, every status named with its robot's namespace
    assert {"r1/risk_estimator: risk check", "r2/risk_estimator: risk check",
            "r1/simulator: execution", "r2/simulator: execution"} <= statuses, statuses
    # the recorder ran in /r1: the bag holds that robot's names, bag-eval finds the namespace
    reader = BagReader(bag)
    assert reader.complete
    names = set(reader.topics)
    assert ifc.SAFE_TRAJECTORY.resolved("r1") in names
    assert all(n.startswith("/r1/") or n == ifc.DIAGNOSTICS.name for n in names), names
    assert ifc.bag_namespace(names) == "/r1"
    ev = evaluate_bag(bag, kinds=("safe",), max_plans=2)    # finds /r1 by itself
    assert ev.run["goal_reached"] and ev.plans and all(p.valid for p in ev.plans)
