"""mcap_recorder and mcap_replay over a real ROS graph (DDS on localhost, each test on its
own domain from the run's pool).

The recorder and the replay run as processes; this test process is the other side (an
rclpy node in its own context). Every process is stopped in a ``finally``.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("density_planner_msgs")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from density_planner_msgs.msg import Obstacle, RiskReport, Scenario, SegmentRisk, SimEvent  # noqa: E402
from density_planner_ros.bag import BagReader, BagWriter  # noqa: E402
from density_planner_ros.bag import qos as qosmod  # noqa: E402
from density_planner_ros.graph.recorder_process import start_recorder  # noqa: E402
from density_planner_ros.graph.processes import ros_env  # noqa: E402
from density_planner_ros.nodes.common import EVENTS, LATCHED, REPORT, STREAM  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402

T0 = 1_700_000_000_000_000_000


class Peer:
    """The test's own rclpy node on a domain."""

    def __init__(self, domain: int):
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("bag_test_peer", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.005)
            if predicate():
                return True
        return predicate()

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()


@pytest.fixture
def peer(request):
    created = []

    def make(domain: int) -> Peer:
        p = Peer(domain)
        created.append(p)
        return p
    yield make
    for p in created:
        p.close()


def scenario_msg() -> Scenario:
    msg = Scenario(system="car", start=[0.0, 0.0, 0.0], goal=[6.0, 0.0], goal_tolerance=0.3)
    msg.header.frame_id = "map"
    msg.obstacles = [Obstacle(radius=0.4)]
    msg.obstacles[0].center.x = 2.5
    return msg


def odom_msg(i: int) -> Odometry:
    msg = Odometry(child_frame_id="base_link")
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1000 + i, 7
    msg.pose.pose.position.x = 0.01 * i
    msg.pose.pose.orientation.w = 1.0
    msg.pose.covariance = (np.eye(6).ravel() * 0.01).tolist()
    return msg


def rosbags_typestore(reader):
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    ts = get_typestore(Stores.EMPTY)
    for t in reader.topics.values():
        ts.register(get_types_from_msg(t.definition, t.msgtype))
    return ts


def check_decodes_everywhere(path: Path) -> int:
    """Every message decodes with mcap_ros2 and with rosbags, both from the schema text in
    the file; a complete file is also read by rosbags' own rosbag2 MCAP reader."""
    r = BagReader(path)
    ts = rosbags_typestore(r)
    n = 0
    for raw, msg in r.decoded():
        assert msg is not None
        ts.deserialize_cdr(raw.data, raw.msgtype)
        n += 1
    if r.complete:
        from rosbags.rosbag2.storage_mcap import McapReader
        mr = McapReader(path)
        mr.open()
        try:
            m = 0
            for conn, _, data in mr.messages(mr.connections):
                ts.deserialize_cdr(data, conn.msgtype)
                m += 1
            assert m == n
        finally:
            mr.close()
    return n


# ----------------------------------------------------------------- recorder
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_recorder_records_raw_cdr_with_qos_and_closes_on_signal(tmp_path, peer, sig, domain_id):
    domain = domain_id
    p = peer(domain)
    pubs = {"/scenario": p.node.create_publisher(Scenario, "/scenario", LATCHED),
            "/odom": p.node.create_publisher(Odometry, "/odom", STREAM),
            "/risk_report": p.node.create_publisher(RiskReport, "/risk_report", REPORT),
            "/sim_events": p.node.create_publisher(SimEvent, "/sim_events", EVENTS)}
    # published before the recorder exists: latched, so it must be in the bag anyway
    t_first = time.time_ns()
    pubs["/scenario"].publish(scenario_msg())
    pubs["/sim_events"].publish(SimEvent(event=SimEvent.HOLDING, hold_id=1, estimate_id=7))
    wire: list[bytes] = []     # what DDS delivers: the publisher's serialization, byte for byte
    p.node.create_subscription(Odometry, "/odom", wire.append, 100, raw=True)
    path = tmp_path / "rec.mcap"
    t_start = time.time_ns()
    rec = start_recorder(path, env=ros_env(domain), log=tmp_path / "rec.log")
    try:
        assert rec.wait_subscribed(list(pubs), timeout=30), rec.log_text()
        # the recorder's readers matched (on /odom the test's own raw reader is the other one)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and any(
                pub.get_subscription_count() < (2 if t == "/odom" else 1)
                for t, pub in pubs.items()):
            time.sleep(0.02)
        time.sleep(0.3)
        sent = []
        for i in range(50):
            m = odom_msg(i)
            pubs["/odom"].publish(m)
            sent.append(serialize_message(m))
            if i % 10 == 0:
                pubs["/risk_report"].publish(RiskReport(plan_id=i, valid=True, total_risk=1e-6 * i,
                                                        segments=[SegmentRisk(per_step=[0.5])]))
            time.sleep(0.02)
        assert p.spin_until(lambda: len(wire) >= len(sent), 10)
        time.sleep(0.3)
        os.killpg(rec.pid, sig)
        assert rec.wait(20) == 0, rec.log_text()
    finally:
        rec.stop()
    t_end = time.time_ns()
    r = BagReader(path)
    assert r.complete and r.profile == "ros2"
    assert {t: i.msgtype for t, i in r.topics.items()} == {
        "/scenario": "density_planner_msgs/msg/Scenario", "/odom": "nav_msgs/msg/Odometry",
        "/risk_report": "density_planner_msgs/msg/RiskReport",
        "/sim_events": "density_planner_msgs/msg/SimEvent"}
    assert r.topics["/scenario"].message_count == 1 and r.topics["/sim_events"].message_count == 1
    assert r.topics["/scenario"].latched and r.topics["/sim_events"].latched
    assert not r.topics["/odom"].latched
    assert r.topics["/odom"].qos[0]["reliability"] == "reliable"
    assert r.topics["/odom"].type_hash.startswith("RIHS01_")
    odom = list(r.messages(["/odom"]))
    # raw CDR as it came over the wire, in order (none lost once the subscription matched)
    assert [m.data for m in odom] == wire
    assert [m.data for m in odom] == sent or len(odom) == len(sent)  # padding bytes may differ
    for m in r.messages():     # publish_time = source time, log_time = receive time
        assert t_first <= m.publish_time <= m.log_time <= t_end
    scen = next(r.messages(["/scenario"]))
    assert scen.publish_time < t_start <= scen.log_time   # sent before the recorder started
    assert check_decodes_everywhere(path) == r.message_count
    # rosbags accepts it as a rosbag2 MCAP: type names and QoS parsed
    from rosbags.rosbag2.storage_mcap import McapReader
    mr = McapReader(path)
    mr.open()
    try:
        conns = {c.topic: c for c in mr.connections}
        assert conns["/scenario"].msgtype == "density_planner_msgs/msg/Scenario"
        q = conns["/scenario"].ext.offered_qos_profiles[0]
        assert (q.durability.name, q.reliability.name) == ("TRANSIENT_LOCAL", "RELIABLE")
        assert mr.metadata.message_count == r.message_count
    finally:
        mr.close()


def test_recorder_killed_leaves_readable_chunks_and_bag_repair_makes_it_whole(tmp_path, peer,
                                                                              domain_id):
    from density_planner_ros.cli import main as cli
    domain = domain_id
    p = peer(domain)
    pub = p.node.create_publisher(Odometry, "/odom", STREAM)
    path = tmp_path / "killed.mcap"
    rec = start_recorder(path, ["/odom"], env=ros_env(domain), log=tmp_path / "rec.log",
                         flush_interval=0.2)
    sent = []
    try:
        assert rec.wait_subscribed(["/odom"], timeout=30), rec.log_text()
        deadline = time.monotonic() + 30
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.3)
        for i in range(100):
            m = odom_msg(i)
            pub.publish(m)
            sent.append(m)
            time.sleep(0.02)
        rec.kill_hard()
    finally:
        rec.stop()
    assert rec.returncode == -signal.SIGKILL
    r = BagReader(path)
    assert not r.complete, "a SIGKILLed recorder cannot have written the summary"
    got = [m.data for m in r.messages()]
    xs = [msg.pose.pose.position.x for _, msg in r.decoded()]
    # complete chunks read back: everything but (at most) the last ~0.2 s + scheduling slack
    assert len(got) >= 50 and xs == [0.01 * i for i in range(len(got))]
    assert check_decodes_everywhere(path) == len(got)
    fixed = tmp_path / "fixed.mcap"
    assert cli(["bag-repair", str(path), str(fixed), "--json"]) == 0
    r2 = BagReader(fixed)
    assert r2.complete and [m.data for m in r2.messages()] == got
    assert r2.topics["/odom"].qos == r.topics["/odom"].qos
    from rosbags.rosbag2.storage_mcap import McapReader
    mr = McapReader(fixed)
    mr.open()
    assert mr.metadata.message_count == len(got)
    mr.close()


# ----------------------------------------------------------------- replay
SPACING_MS = [15, 60, 30, 75, 20, 45, 35, 70, 25, 50]


def replay_bag(tmp_path: Path, kind: str, n: int = 40) -> tuple[Path, list[int], list[str]]:
    """/chatter (String, volatile) with irregular spacing + /scenario (latched) at the start,
    written by our writer or in rosbag2's layout by rosbags' rosbag2 writer."""
    times, texts = [], []
    t = T0
    for i in range(n):
        t += SPACING_MS[i % len(SPACING_MS)] * 1_000_000
        times.append(t)
        texts.append(f"msg {i}")
    scen = serialize_message(scenario_msg())
    if kind == "ours":
        path = tmp_path / "ours.mcap"
        with BagWriter(path) as w:
            w.add_topic("/scenario", "density_planner_msgs/msg/Scenario",
                        qos=[qosmod.profile("unknown", 0, durability="transient_local")])
            w.add_topic("/chatter", "std_msgs/msg/String", qos=[qosmod.profile()])
            w.write("/scenario", scen, T0)
            for ti, s in zip(times, texts):
                w.write("/chatter", serialize_message(String(data=s)), ti, ti - 50_000)
        return path, times, texts
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.metadata import parse_qos
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    from density_planner_ros.bag.schema import message_definition
    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(get_types_from_msg(message_definition("density_planner_msgs/msg/Scenario"),
                                   "density_planner_msgs/msg/Scenario"))
    path = tmp_path / "rosbag2_bag"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        latched = parse_qos(qosmod.dump_qos([qosmod.profile("unknown", 0,
                                                            durability="transient_local")]))
        c_s = w.add_connection("/scenario", "density_planner_msgs/msg/Scenario", typestore=ts,
                               offered_qos_profiles=latched)
        c_c = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts,
                               offered_qos_profiles=parse_qos(qosmod.dump_qos([qosmod.profile()])))
        w.write(c_s, T0, scen)
        for ti, s in zip(times, texts):
            w.write(c_c, ti, serialize_message(String(data=s)))
    return path, times, texts


def start_replay(bag: Path, domain: int, log: Path, *args: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "density_planner_ros.cli", "replay", str(bag), *args]
    with open(log, "wb") as fh:
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=fh, env=ros_env(domain),
                                start_new_session=True)


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(5)


@pytest.mark.parametrize("kind", ["ours", "rosbag2"])
def test_replay_same_messages_same_order_spacing_scaled_by_rate(tmp_path, peer, kind, domain_id):
    domain = domain_id
    bag, times, texts = replay_bag(tmp_path, kind)
    p = peer(domain)
    got: list[tuple[str, float]] = []
    scen: list[bytes] = []
    p.node.create_subscription(String, "/chatter", lambda m: got.append((m.data, time.monotonic())),
                               QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    p.node.create_subscription(Scenario, "/scenario", scen.append,
                               QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL),
                               raw=True)
    rate = 2.0
    proc = start_replay(bag, domain, tmp_path / "replay.log", "--rate", str(rate),
                        "--wait-for-subscribers", "20", "--delay", "0.3", "--json")
    try:
        assert p.spin_until(lambda: len(got) >= len(texts) or proc.poll() not in (None, 0), 40), \
            (tmp_path / "replay.log").read_text()
        out, _ = proc.communicate(timeout=20)
    finally:
        stop(proc)
    assert proc.returncode == 0
    stats = json.loads(out.decode().strip().splitlines()[-1])
    assert stats["published"] == len(texts) + 1
    assert [g[0] for g in got] == texts                   # same messages, same order
    recorded = [m.data for m in BagReader(bag if bag.suffix == ".mcap" else
                                          next(bag.glob("*.mcap"))).messages(["/scenario"])]
    assert scen == recorded                   # the recorded bytes, not a re-encoding
    want = (np.asarray(times) - times[0]) * 1e-9 / rate
    have = np.asarray([g[1] for g in got]) - got[0][1]
    # spacing, not the first message's own delivery latency (which shifts all the others)
    err = np.abs(have - want - np.median(have - want))
    slope = np.polyfit(want, have, 1)[0]
    print(f"{kind}: replay spacing error median {np.median(err) * 1e3:.1f} ms, "
          f"max {err.max() * 1e3:.1f} ms over {want[-1]:.2f} s; arrival over schedule "
          f"{slope:.3f}")
    # on the schedule as a whole (the median message, the fitted rate); a single late
    # arrival is the machine's (62 ms once with a demo beside the suite), bounded generously
    assert np.median(err) < 0.010 and err.max() < 0.5
    assert abs(slope - 1.0) < 0.05                    # the rate factor itself


def test_replayed_latched_topic_reaches_late_joiner_and_start_duration_window(tmp_path, peer,
                                                                              domain_id):
    domain = domain_id
    bag, times, texts = replay_bag(tmp_path, "ours", n=40)
    start, duration = 0.5, 0.6
    window = [s for t, s in zip(times, texts)
              if T0 + start * 1e9 <= t < T0 + (start + duration) * 1e9]
    assert 5 < len(window) < len(texts)
    p = peer(domain)
    early: list[str] = []
    p.node.create_subscription(String, "/chatter", lambda m: early.append(m.data),
                               QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    log = tmp_path / "replay.log"
    proc = start_replay(bag, domain, log, "--start", str(start), "--duration", str(duration),
                        "--wait-for-subscribers", "5", "--delay", "0.2", "--linger", "30")
    try:
        # wait until the replay has published everything and only lingers
        assert p.spin_until(lambda: "done; keeping the publishers" in log.read_text()
                            or proc.poll() is not None, 40), log.read_text()
        assert proc.poll() is None, log.read_text()
        late_latched: list[bytes] = []
        late_volatile: list[str] = []
        p.node.create_subscription(Scenario, "/scenario", late_latched.append,
                                   QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL),
                                   raw=True)
        p.node.create_subscription(String, "/chatter", lambda m: late_volatile.append(m.data), 10)
        assert p.spin_until(lambda: bool(late_latched), 15), "latched /scenario did not arrive"
        p.spin_until(lambda: False, 0.5)
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(15)
    finally:
        stop(proc)
    assert proc.returncode == 0
    # the scenario was recorded before --start: published as the latched state, still latched
    assert late_latched == [m.data for m in BagReader(bag).messages(["/scenario"])]
    assert late_volatile == []                 # a volatile topic does not replay history
    assert early == window                     # exactly the --start/--duration window


@pytest.mark.parametrize("depth", [100, 1000])
def test_a_stalled_recorder_keeps_queue_depth_messages_of_a_topic(tmp_path, depth, domain_id):
    """The recorder's executor starved (here: not spun at all) while 600 /clock messages
    arrive: its subscription keeps the newest ``queue_depth`` of them, and every one it
    kept is written once it runs again. (At the default 1000 a 200 Hz /clock survives a
    5 s stall; a depth of 100 loses all but the last half second.)"""
    from rclpy.qos import HistoryPolicy
    from rosgraph_msgs.msg import Clock
    from density_planner_ros.nodes.mcap_recorder import McapRecorder
    domain = domain_id
    sent = 600
    peer = Peer(domain)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    rec = None
    try:
        # the writer keeps everything it sends: only the recorder's queue can drop
        pub = peer.node.create_publisher(Clock, "/clock", QoSProfile(
            depth=sent, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE))
        rec = McapRecorder(str(tmp_path / "stall.mcap"), ["/clock"], queue_depth=depth,
                           context=ctx)
        deadline = time.monotonic() + 20
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert pub.get_subscription_count() == 1
        for i in range(sent):
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = 1000, i
            pub.publish(msg)
        time.sleep(1.0)                        # delivered to the recorder's reader, not taken
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(rec)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and rec.writer.message_count < min(depth, sent):
            executor.spin_once(timeout_sec=0.05)
        for _ in range(20):                    # and nothing beyond what it kept
            executor.spin_once(timeout_sec=0.01)
        executor.shutdown(timeout_sec=1.0)
        rec.close()
    finally:
        if rec is not None:
            rec.destroy_node()
        ctx.try_shutdown()
        peer.close()
    r = BagReader(tmp_path / "stall.mcap")
    stamps = [msg.clock.nanosec for _, msg in r.decoded()]
    assert stamps == list(range(sent - min(depth, sent), sent))   # the newest, in order
