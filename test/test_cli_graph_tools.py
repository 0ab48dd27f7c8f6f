"""The ros2 stand-ins a ROS user reaches for, against running nodes over real DDS:
``node list``, ``topic list|info|hz``, ``service call`` and ``lifecycle nodes|get|set``.

Each command is its own process (``python -m density_planner_ros.cli``, localhost
discovery); what it prints is checked against the graph as the test's own rclpy node
(ros_probe.Probe) sees it, on a domain of the run's pool (test/ros_domains.py): a simulator
and an unmanaged risk_estimator (no lifecycle manager: the test drives its transitions).
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("density_planner_msgs")

from ros_probe import Probe, one_line_error  # noqa: E402

from lifecycle_msgs.srv import GetState  # noqa: E402

from density_planner_ros.graph.processes import ProcessGroup, node_command, ros_env  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "density_planner_ros.cli"]


def cli(graph: Probe, args: list[str], timeout: float = 180.0) -> subprocess.CompletedProcess:
    """One stand-in command as its own process, on the domain of ``graph``'s nodes."""
    return subprocess.run(CLI + args, capture_output=True, text=True, timeout=timeout,
                          env=ros_env(graph.domain_id), cwd=ROOT)


def ok(res: subprocess.CompletedProcess) -> str:
    assert res.returncode == 0 and "Traceback" not in res.stderr, (res.returncode, res.stderr)
    return res.stdout


def until(graph: Probe, args: list[str], predicate, deadline_s: float = 90.0) -> str:
    """Run a listing until its output satisfies ``predicate`` (discovery on a loaded
    machine may need more than one spin); returns that output."""
    deadline = time.monotonic() + deadline_s
    while True:
        out = ok(cli(graph, args))
        if predicate(out) or time.monotonic() > deadline:
            return out


@pytest.fixture(scope="module")
def graph(tmp_path_factory, ros_domains):
    with ros_domains.lease() as domain:
        yield from _graph(domain, tmp_path_factory.mktemp("graph_logs"))


def _graph(domain: int, logs: Path):
    group = ProcessGroup(domain, logs)
    sim = group.start("simulator", node_command("simulator", {"system": "car"}))
    est = group.start("risk_estimator", node_command("risk_estimator", {"system": "car"}))
    probe = Probe(domain, "graph_tools_probe")
    try:
        assert probe.spin_until(lambda: probe.has_service("/simulator/get_parameters")
                                and probe.has_service("/risk_estimator/get_state"), 120,
                                group), sim.tail() + est.tail()
        yield probe
    finally:
        probe.close()
        group.stop()


def _probe_nodes(probe: Probe) -> set[str]:
    return {(ns.rstrip("/") + "/" + n) for n, ns in probe.node.get_node_names_and_namespaces()}


def test_node_list_prints_the_graphs_nodes_sorted_without_hidden_ones(graph):
    want = {"/simulator", "/risk_estimator", "/graph_tools_probe"}
    out = until(graph, ["node", "list"], lambda o: want <= set(o.split()))
    names = out.split()
    assert want <= set(names), out
    assert names == sorted(names) and not any("/_" in n for n in names)
    assert set(names) <= _probe_nodes(graph) | {"/graph_tools_probe"}
    count = until(graph, ["node", "list", "--count-nodes"], lambda o: int(o) >= 3)
    assert int(count) >= 3


def test_topic_list_with_types_matches_the_graph(graph):
    out = until(graph, ["topic", "list", "-t"], lambda o: "/odom [" in o and "/scenario [" in o)
    rows = dict(re.fullmatch(r"(\S+) \[(.+)\]", ln).groups() for ln in out.splitlines())
    assert rows["/odom"] == "nav_msgs/msg/Odometry"
    assert rows["/scenario"] == "density_planner_msgs/msg/Scenario"
    seen = {n: ", ".join(t) for n, t in graph.node.get_topic_names_and_types()}
    for name, types in rows.items():
        assert seen.get(name, types) == types, name
    assert list(rows) == sorted(rows)


def test_topic_info_counts_the_endpoints(graph):
    out = ok(cli(graph, ["topic", "info", "/odom", "--timeout", "60"]))
    pubs = graph.node.count_publishers("/odom")
    assert out.splitlines()[:2] == ["Type: nav_msgs/msg/Odometry", f"Publisher count: {pubs}"]
    assert pubs == 1 and re.fullmatch(r"Subscription count: \d+", out.splitlines()[2])
    verbose = ok(cli(graph, ["topic", "info", "-v", "/scenario", "--timeout", "60"]))
    assert "Node name: simulator" in verbose and "Endpoint type: PUBLISHER" in verbose
    assert "  Durability: TRANSIENT_LOCAL" in verbose     # /scenario is latched
    one_line_error(cli(graph, ["topic", "info", "/not_there", "--timeout", "2"]), 2,
                   "unknown topic /not_there")


def test_topic_hz_prints_self_consistent_windows(graph):
    out = ok(cli(graph, ["topic", "hz", "/odom", "--window", "20", "--timeout", "8"]))
    blocks = re.findall(r"average rate: ([\d.]+)\n\tmin: ([\d.]+)s max: ([\d.]+)s "
                        r"std dev: ([\d.]+)s window: (\d+)", out)
    assert blocks, out
    for rate, lo, hi, std, window in blocks:
        rate, lo, hi, std = float(rate), float(lo), float(hi), float(std)
        assert 2 <= int(window) <= 21
        # the mean period lies between the shortest and the longest (3 printed decimals)
        assert lo - 1e-3 <= 1.0 / rate <= hi + 1e-3 and 0 <= std <= hi
    one_line_error(cli(graph, ["topic", "hz", "/odom", "--window", "1"]), 2, "--window")


def test_service_call_prints_request_and_response(graph):
    out = ok(cli(graph, ["service", "call", "/simulator/get_parameters",
                  "rcl_interfaces/srv/GetParameters", "{names: [system]}", "--timeout", "60"]))
    # ros2cli's line while the service is not yet discovered
    out = out.removeprefix("waiting for service to become available...\n")
    assert out.startswith("requester: making request: "
                          "rcl_interfaces.srv.GetParameters_Request(names=['system'])\n\n"
                          "response:\nrcl_interfaces.srv.GetParameters_Response("), out
    assert "string_value='car'" in out
    res = json.loads(ok(cli(graph, ["service", "call", "/simulator/get_parameters",
                             "{names: [system]}", "--json", "--timeout", "60"])))
    assert res["type"] == "rcl_interfaces/srv/GetParameters"
    assert res["response"]["values"][0]["string_value"] == "car"
    one_line_error(cli(graph, ["service", "call", "/simulator/get_parameters",
                        "rcl_interfaces/srv/GetParameters", "{nmes: [system]}"]), 2,
                   "no field 'nmes'")
    one_line_error(cli(graph, ["service", "call", "/nothing_here", "--timeout", "2"]), 2,
                   "service /nothing_here not found")


def _state_id(probe: Probe) -> int:
    client = probe.node.create_client(GetState, "/risk_estimator/get_state")
    try:
        return probe.call(client, GetState.Request(), 30.0).current_state.id
    finally:
        probe.node.destroy_client(client)


def test_lifecycle_nodes_get_and_set_drive_a_managed_node(graph):
    out = until(graph, ["lifecycle", "nodes"], lambda o: "/risk_estimator" in o.split())
    assert "/risk_estimator" in out.split() and "/simulator" not in out.split()
    start = _state_id(graph)
    assert start == 1      # unconfigured: no lifecycle manager in this domain
    assert ok(cli(graph, ["lifecycle", "get", "risk_estimator", "--timeout", "60"])) == \
        "unconfigured [1]\n"
    line = one_line_error(cli(graph, ["lifecycle", "set", "risk_estimator", "configur"]), 2,
                          "unknown transition 'configur'", "did you mean 'configure'?")
    print(line)
    assert ok(cli(graph, ["lifecycle", "set", "/risk_estimator", "configure", "--timeout", "120"])
              ) == "Transitioning successful\n"
    assert _state_id(graph) == 2
    got = json.loads(ok(cli(graph, ["lifecycle", "get", "risk_estimator", "--json"])))
    assert got == {"node": "/risk_estimator", "state": "inactive", "id": 2}
    assert ok(cli(graph, ["lifecycle", "set", "risk_estimator", "activate", "--timeout", "60"])) == \
        "Transitioning successful\n"
    assert _state_id(graph) == 3
    one_line_error(cli(graph, ["lifecycle", "get", "simulator", "--timeout", "2"]), 2,
                   "not a managed (lifecycle) node")
