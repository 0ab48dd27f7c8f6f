"""A running simulator process publishes simulated time on /clock and a complete REP 105
TF tree, read back over DDS (its own domain, localhost).

At ``rate`` 4: /clock advances 4 simulated seconds per wall second and runs ahead of the
wall clock; every stamp of /tf, /odom and /state_estimate is a /clock time (monotone, never
the wall clock); /tf_static holds map -> odom, /tf odom -> base_link equal to the state
estimate at the same stamp, so every frame is reachable from map; /odom is in odom.
"""
from __future__ import annotations

import math
import time

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("tf2_msgs")

from nav_msgs.msg import Odometry  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402

from density_planner_ros.graph.processes import ProcessGroup, node_command  # noqa: E402
from density_planner_ros.graph import interfaces as ifc  # noqa: E402
from density_planner_ros.nodes.common import qos_of  # noqa: E402
from ros_probe import Probe  # noqa: E402

RATE = 4.0


def _s(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def test_clock_and_tf_tree_of_a_running_simulator(tmp_path, domain_id):
    group = ProcessGroup(domain_id, tmp_path / "logs")
    probe = Probe(domain_id, "tf_probe")
    got: dict[str, list] = {"tf": [], "tf_static": [], "clock": [], "odom": [], "est": []}
    n = probe.node
    tf_seen: list[float] = []          # monotonic time at which each /tf message arrived
    n.create_subscription(TFMessage, "/tf", lambda m: (got["tf"].append(m),
                                                       tf_seen.append(time.monotonic())),
                          qos_of(ifc.TF))
    n.create_subscription(TFMessage, "/tf_static", got["tf_static"].append,
                          qos_of(ifc.TF_STATIC))
    n.create_subscription(Clock, "/clock", lambda m: got["clock"].append(
        (time.monotonic(), time.time(), _s(m.clock))), qos_of(ifc.CLOCK))
    n.create_subscription(Odometry, "/odom", got["odom"].append, qos_of(ifc.ODOM))
    n.create_subscription(Odometry, "/state_estimate", got["est"].append,
                          qos_of(ifc.STATE_ESTIMATE))
    try:
        sim = group.start("simulator", node_command("simulator", {
            "system": "car", "rate": RATE, "use_sim_time": True}))
        assert probe.spin_until(lambda: len(got["clock"]) > 5 and got["tf_static"], 30,
                                group), "no /clock or /tf_static from the simulator"
        got["clock"].clear()
        probe.spin_for(4.0)
    finally:
        probe.close()
        codes = group.stop()
    assert codes["simulator"] == 0, sim.tail()

    # /clock: simulated time at RATE x wall time, ahead of the wall clock, monotone
    (w0, _, c0), (w1, wall1, c1) = got["clock"][0], got["clock"][-1]
    assert (c1 - c0) / (w1 - w0) == pytest.approx(RATE, rel=0.15)
    assert c1 - wall1 > 0.5 * (RATE - 1) * (w1 - w0)       # not the wall clock
    clock = [c for _, _, c in got["clock"]]
    assert clock == sorted(clock)

    # the tree: map -> odom (static, identity) and odom -> base_link; all reach map
    static = [t for m in got["tf_static"] for t in m.transforms]
    assert [(t.header.frame_id, t.child_frame_id) for t in static] == [("map", "odom")]
    tr = static[0].transform
    assert (tr.translation.x, tr.translation.y, tr.translation.z, tr.rotation.w) == \
        (0.0, 0.0, 0.0, 1.0)
    dynamic = [t for m in got["tf"] for t in m.transforms]
    assert len(dynamic) > 20
    parent = {t.child_frame_id: t.header.frame_id for t in static + dynamic}
    assert parent == {"odom": "map", "base_link": "odom"}
    for frame in parent:
        seen = set()
        while frame != "map":
            assert frame not in seen and frame in parent, f"{frame} does not reach map"
            seen.add(frame)
            frame = parent[frame]

    # stamps: simulated time (within /clock's range, monotone), odom -> base_link is the
    # state estimate of the same stamp, /odom in odom
    stamps = [_s(t.header.stamp) for t in dynamic]
    assert stamps == sorted(stamps)
    # /tf and /clock are separate readers: the last /tf can arrive before the /clock sample
    # published just ahead of it, so its upper bound is the clock extrapolated at RATE to the
    # moment the /tf arrived (never ahead of what the simulator's clock could have reached)
    ahead = RATE * max(0.0, tf_seen[-1] - w1)
    assert c0 - 0.5 <= stamps[-1] <= c1 + ahead + 0.5 and stamps[-1] - time.time() > 1.0
    est = {_s(m.header.stamp): m for m in got["est"]}
    matched = [t for t in dynamic if _s(t.header.stamp) in est]
    assert len(matched) >= 0.8 * len(dynamic)
    for t in matched:
        p = est[_s(t.header.stamp)].pose.pose
        assert est[_s(t.header.stamp)].header.frame_id == "map"
        assert (t.transform.translation.x, t.transform.translation.y) == (p.position.x,
                                                                           p.position.y)
        assert t.transform.rotation.z == p.orientation.z
    odom = got["odom"][-1]
    assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")
    assert math.isclose(_s(odom.header.stamp), stamps[-1], abs_tol=1.0)
