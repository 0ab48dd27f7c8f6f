"""Every node publishes diagnostic_msgs/DiagnosticArray on /diagnostics every
``diagnostics_period``: worker alive, last success (time and age), queue depth, refusals
by reason, stale / invalid inputs. The four nodes of the closed loop on the default car
world, on the test's own domain, watched until each has reported a success.
"""
from __future__ import annotations

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("density_planner_msgs")

from process_support import DEEP, Probe, diagnostics_by_node, finite  # noqa: E402

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402

from density_planner_ros.graph.processes import NODES, ProcessGroup, manager_command, node_command
from density_planner_ros.demo.closed_loop import demo_overrides
from density_planner_ros.core.model.config import load_system_config  # noqa: E402
from density_planner_ros.core.world.demo_worlds import default_world_path, load_world  # noqa: E402

STATUS = {"risk_estimator": "risk_estimator: risk check",
          "reference_planner": "reference_planner: planning",
          "replanner": "replanner: algorithm 1", "simulator": "simulator: execution"}
COMMON = ("worker_alive", "successes", "last_success_age_s", "last_success_time",
          "queue_depth", "refused_total", "last_refusal", "stale_inputs", "invalid_inputs")


def test_every_node_publishes_diagnostics(tmp_path, domain_id):
    wfile = default_world_path("car")
    overrides = demo_overrides(load_world(wfile, load_system_config("car")), wfile)
    group = ProcessGroup(domain_id, tmp_path / "logs")
    probe = Probe(domain_id, "diagnostics_watch")
    arrays: list = []
    probe.node.create_subscription(DiagnosticArray, "/diagnostics", arrays.append, DEEP)
    try:
        for name in NODES:
            group.start(name, node_command(name, overrides[name]))
        group.start("lifecycle_manager", manager_command())     # brings risk_estimator up

        def every_node_succeeded():
            d = diagnostics_by_node(arrays)
            return all(STATUS[n] in d and finite(d[STATUS[n]].get("last_success_age_s", ""))
                       for n in NODES)
        probe.spin_until(every_node_succeeded, 90, group)
        seen = diagnostics_by_node(arrays)
    finally:
        probe.close()
        codes = group.stop()
    print({n: {k: seen.get(STATUS[n], {}).get(k) for k in COMMON} for n in NODES})
    for name in NODES:
        assert STATUS[name] in seen, f"no /diagnostics from {name}: {sorted(seen)}"
        d = seen[STATUS[name]]
        missing = [k for k in COMMON if k not in d]
        assert not missing, (name, missing)
        assert d["worker_alive"] == "true" and d["level"] != "2", (name, d)
        assert finite(d["last_success_age_s"]) and int(d["successes"]) >= 1, (name, d)
    assert int(seen[STATUS["risk_estimator"]]["service_queue_depth"]) >= 100
    assert all(c == 0 for c in codes.values()), codes
