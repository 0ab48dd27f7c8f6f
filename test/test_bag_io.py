"""The MCAP layer (density_planner_ros.bag) without a ROS graph: schema text, QoS metadata,
writer layout, reading complete and cut-short files, repair, and interoperability with
rosbags (rosbag2 reader/writer) and mcap_ros2 (decoding from the file's schema text only)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from density_planner_ros.bag import (BagReader, BagWriter, export_rosbag2_dir,
                                     message_definition, repair, scan)
from density_planner_ros.bag import qos as qosmod
from density_planner_ros.bag.schema import SEPARATOR, dependencies, split_definition

ROOT = Path(__file__).resolve().parents[1]
rosbags = pytest.importorskip("rosbags")
from rosbags.rosbag2 import Reader as Rosbag2Reader  # noqa: E402
from rosbags.rosbag2 import StoragePlugin, Writer as Rosbag2Writer  # noqa: E402
from rosbags.rosbag2.storage_mcap import McapReader  # noqa: E402
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

CUSTOM = ("Obstacle", "Scenario", "ReferenceTrajectory", "SegmentRisk", "RiskReport")
TYPES = {"/scenario": "density_planner_msgs/msg/Scenario",
         "/safe_trajectory": "density_planner_msgs/msg/ReferenceTrajectory",
         "/risk_report": "density_planner_msgs/msg/RiskReport",
         "/odom": "nav_msgs/msg/Odometry",
         "/sim_events": "std_msgs/msg/String"}
LATCHED = qosmod.profile(depth=1, durability="transient_local")


def typestore_from_text(types: dict[str, str]):
    """A rosbags typestore knowing only what the given schema texts define."""
    ts = get_typestore(Stores.EMPTY)
    for name, text in types.items():
        ts.register(get_types_from_msg(text, name))
    return ts


@pytest.fixture(scope="module")
def cdr():
    """CDR bytes of one message per topic, serialized by rosbags from the generated schemas
    (independent of rclpy), plus the typestore."""
    ts = typestore_from_text({t: message_definition(t) for t in TYPES.values()})
    M = {k: ts.types[v] for k, v in TYPES.items()}
    Time = ts.types["builtin_interfaces/msg/Time"]
    Header = ts.types["std_msgs/msg/Header"]
    Point = ts.types["geometry_msgs/msg/Point"]
    import numpy as np

    def header(i):
        return Header(stamp=Time(sec=100 + i, nanosec=5), frame_id="map")

    def make(topic: str, i: int):
        if topic == "/scenario":
            Ob = ts.types["density_planner_msgs/msg/Obstacle"]
            return M[topic](header=header(i), system="car", start=np.zeros(3),
                            goal=np.array([6.0, 0.0]), goal_tolerance=0.3,
                            obstacles=[Ob(center=Point(x=2.5, y=0.1, z=0.0), radius=0.4)])
        if topic == "/safe_trajectory":
            return M[topic](header=header(i), plan_id=1000 + i, system="car", dt=0.02,
                            steps_per_segment=2, state_dim=3, control_dim=2,
                            states=np.arange(9, dtype=float) + i, controls=np.ones(2))
        if topic == "/risk_report":
            Seg = ts.types["density_planner_msgs/msg/SegmentRisk"]
            return M[topic](header=header(i), plan_id=1000 + i, valid=True, reason="", safe=True,
                            threshold=1e-4, total_risk=1e-6 * i, estimator="importance/network",
                            samples=1000, compute_time=0.01,
                            segments=[Seg(index=0, risk=1e-6 * i, per_step=np.full(2, 1e-7),
                                          safe=True, compute_time=0.01)])
        if topic == "/odom":
            return ts.types["nav_msgs/msg/Odometry"](
                header=header(i), child_frame_id="base_link",
                pose=ts.types["geometry_msgs/msg/PoseWithCovariance"](
                    pose=ts.types["geometry_msgs/msg/Pose"](
                        position=Point(x=0.1 * i, y=0.0, z=0.0),
                        orientation=ts.types["geometry_msgs/msg/Quaternion"](
                            x=0.0, y=0.0, z=0.0, w=1.0)),
                    covariance=np.eye(6).ravel() * 0.01),
                twist=ts.types["geometry_msgs/msg/TwistWithCovariance"](
                    twist=ts.types["geometry_msgs/msg/Twist"](
                        linear=ts.types["geometry_msgs/msg/Vector3"](x=1.0, y=0.0, z=0.0),
                        angular=ts.types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.1)),
                    covariance=np.zeros(36)))
        return M[topic](data=json.dumps({"event": "holding", "hold_id": i}))

    return ts, lambda topic, i: ts.serialize_cdr(make(topic, i), TYPES[topic])


def write_bag(path: Path, cdr, n: int = 60, **kw) -> list[tuple[str, int, bytes]]:
    """A bag with every topic; returns the (topic, log_time, data) written, in order."""
    _, ser = cdr
    written = []
    t0 = 1_700_000_000_000_000_000
    with BagWriter(path, **kw) as w:
        for topic, typ in TYPES.items():
            w.add_topic(topic, typ, qos=[LATCHED if topic in ("/scenario", "/safe_trajectory",
                                                              "/sim_events")
                                         else qosmod.profile()], type_hash="RIHS01_" + "0" * 64)
        for i in range(n):
            topic = list(TYPES)[i % len(TYPES)] if i else "/scenario"
            data = bytes(ser(topic, i))
            t = t0 + i * 10_000_000
            w.write(topic, data, t, t - 1000, sequence=i)
            written.append((topic, t, data))
    return written


# ----------------------------------------------------------------- schema text
def test_schema_text_has_every_dependency_once_in_rosbag2_order():
    text = message_definition("density_planner_msgs/msg/RiskReport")
    own = (ROOT / "msg_defs" / "msg" / "RiskReport.msg").read_text()
    assert text.startswith(own)
    headers = [line for line in text.split("\n") if line.startswith("MSG: ")]
    # depth first, sorted per level, each type once: SegmentRisk, Header, then Header's Time
    assert headers == ["MSG: density_planner_msgs/SegmentRisk", "MSG: std_msgs/Header",
                       "MSG: builtin_interfaces/Time"]
    assert text.count(SEPARATOR) == 3
    parts = split_definition(text, "density_planner_msgs/msg/RiskReport")
    assert set(parts) == {"density_planner_msgs/msg/RiskReport",
                          "density_planner_msgs/msg/SegmentRisk", "std_msgs/msg/Header",
                          "builtin_interfaces/msg/Time"}
    for name in CUSTOM:
        full = message_definition(f"density_planner_msgs/{name}")
        for dep in dependencies((ROOT / "msg_defs" / "msg" / f"{name}.msg").read_text(),
                                "density_planner_msgs"):
            assert f"MSG: {dep}\n" in full


def test_schema_text_of_standard_types():
    odom = message_definition("nav_msgs/msg/Odometry")
    names = [line[5:] for line in odom.split("\n") if line.startswith("MSG: ")]
    assert len(names) == len(set(names))
    assert {"geometry_msgs/PoseWithCovariance", "geometry_msgs/Point", "std_msgs/Header",
            "builtin_interfaces/Time"} <= set(names)
    markers = message_definition("visualization_msgs/msg/MarkerArray")
    assert "MSG: builtin_interfaces/Duration" in markers


# ----------------------------------------------------------------- QoS metadata
def test_qos_yaml_versions_and_replay_offers():
    v9 = qosmod.dump_qos([LATCHED])
    assert "durability: transient_local" in v9 and "9223372036854775807" in v9
    v8 = yaml.safe_dump([{"history": 3, "depth": 0, "reliability": 1, "durability": 1,
                          "deadline": {"sec": 2147483647, "nsec": 4294967295},
                          "lifespan": {"sec": 0, "nsec": 0}, "liveliness": 1,
                          "liveliness_lease_duration": {"sec": 0, "nsec": 0},
                          "avoid_ros_namespace_conventions": False}])
    p8 = qosmod.parse_qos(v8)[0]
    assert (p8["history"], p8["reliability"], p8["durability"]) == \
        ("unknown", "reliable", "transient_local")
    assert p8["deadline"] == qosmod.INFINITE          # Foxy-era fastrtps "infinite"
    assert qosmod.is_latched([p8])
    offer = qosmod.offer_for_replay([p8])
    assert offer["durability"] == "transient_local" and offer["history"] == "keep_last"
    assert offer["depth"] == qosmod.DEFAULT_DEPTH       # depth unknown from discovery
    assert qosmod.offer_for_replay([LATCHED])["depth"] == 1
    mixed = qosmod.request_for_offers([LATCHED, qosmod.profile(reliability="best_effort")])
    assert (mixed["reliability"], mixed["durability"]) == ("best_effort", "volatile")
    assert qosmod.parse_qos(qosmod.dump_qos([p8])) == [p8]


# ----------------------------------------------------------------- writer layout
def test_written_bag_is_rosbag2_layout_and_decodes_everywhere(tmp_path, cdr):
    path = tmp_path / "run.mcap"
    written = write_bag(path, cdr, n=120, chunk_size=4096)
    with open(path, "rb") as fh:
        r = make_reader(fh)
        header, summary = r.get_header(), r.get_summary()
    assert header.profile == "ros2"
    assert summary.statistics.message_count == len(written)
    assert len(summary.chunk_indexes) > 1
    assert all(ci.compression == "zstd" and ci.message_index_offsets
               for ci in summary.chunk_indexes)
    for sch in summary.schemas.values():
        assert sch.encoding == "ros2msg" and sch.name.count("/") == 2
    for ch in summary.channels.values():
        assert ch.message_encoding == "cdr"
        assert qosmod.parse_qos(ch.metadata["offered_qos_profiles"])
    # mcap_ros2: decode every message from the schema text in the file
    factory = DecoderFactory()
    with open(path, "rb") as fh:
        got = []
        for schema, channel, message in make_reader(fh).iter_messages(log_time_order=True):
            dec = factory.decoder_for(channel.message_encoding, schema)
            got.append((channel.topic, message.log_time, dec(message.data)))
    assert [(t, lt) for t, lt, _ in got] == [(t, lt) for t, lt, _ in written]
    scen = next(m for t, _, m in got if t == "/scenario")
    assert scen.obstacles[0].radius == 0.4 and scen.system == "car"
    rep = [m for t, _, m in got if t == "/risk_report"][-1]
    assert rep.segments[0].per_step == [1e-7, 1e-7] and rep.estimator == "importance/network"
    # rosbags' rosbag2 MCAP storage reader, typestore from the bag's own schema text only
    mr = McapReader(path)
    mr.open()
    try:
        ts = typestore_from_text({c.msgtype: c.msgdef.data for c in mr.connections})
        conns = {c.topic: c for c in mr.connections}
        assert {c.msgtype for c in mr.connections} == set(TYPES.values())
        assert conns["/scenario"].ext.offered_qos_profiles[0].durability.name == \
            "TRANSIENT_LOCAL"
        assert conns["/odom"].ext.offered_qos_profiles[0].durability.name == "VOLATILE"
        n = 0
        for conn, _, raw in mr.messages(mr.connections):
            ts.deserialize_cdr(raw, conn.msgtype)
            n += 1
        assert n == len(written)
    finally:
        mr.close()
    # ...and as a rosbag2 bag directory (metadata.yaml), as `ros2 bag record -s mcap` leaves it
    bag_dir = export_rosbag2_dir(path, tmp_path / "run_bag")
    with Rosbag2Reader(bag_dir) as rr:
        assert rr.message_count == len(written)
        assert {c.topic: c.msgcount for c in rr.connections}["/scenario"] == \
            sum(1 for t, _, _ in written if t == "/scenario")
    meta = BagReader(path).rosbag2_metadata()
    assert meta["message_count"] == len(written) and meta["storage_identifier"] == "mcap"


# ----------------------------------------------------------------- cut short, repair
def test_truncated_bag_reads_complete_chunks_and_repairs(tmp_path, cdr):
    path = tmp_path / "full.mcap"
    written = write_bag(path, cdr, n=200, chunk_size=2048)
    data = path.read_bytes()
    with open(path, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    assert len(chunks) >= 4
    # cut inside the third chunk: exactly the first two chunks' messages must come back
    third = chunks[2]
    cut = third.chunk_start_offset + third.chunk_length // 2
    short = tmp_path / "short.mcap"
    short.write_bytes(data[:cut])
    expected = [w for w in written if w[1] <= chunks[1].message_end_time]
    r = BagReader(short)
    assert not r.complete and "truncated" in r.scan_result.problem
    got = [(m.topic, m.log_time, m.data) for m in r.messages()]
    assert got == expected
    for raw, msg in r.decoded():        # every recovered message decodes (schema in the file)
        assert msg is not None
    fixed = tmp_path / "fixed.mcap"
    rep = repair(short, fixed)
    assert not rep.was_complete and rep.messages == len(expected)
    r2 = BagReader(fixed)
    assert r2.complete and r2.message_count == len(expected)
    assert [(m.topic, m.log_time, m.data) for m in r2.messages()] == expected
    assert r2.topics["/scenario"].latched and r2.topics["/odom"].type_hash.startswith("RIHS01_")
    mr = McapReader(fixed)     # rosbags accepts the repaired file (it refuses the cut one)
    mr.open()
    assert mr.metadata.message_count == len(expected)
    mr.close()
    # any cut point: never an exception, never a message from an incomplete chunk
    for cut in range(9, len(data), max(1, len(data) // 37)):
        part = tmp_path / "part.mcap"
        part.write_bytes(data[:cut])
        res = scan(part)
        assert len(res.messages) <= len(written)
        assert [m.log_time for m in res.messages] == [w[1] for w in written[:len(res.messages)]]
    # a complete file is left as it is (in place)
    before = BagReader(path).message_count
    assert repair(path).was_complete and BagReader(path).message_count == before


def test_reads_a_rosbag2_mcap_bag_written_by_rosbags(tmp_path, cdr):
    """rosbag2's own layout (bag directory + metadata.yaml, QoS v9 strings, rosbags' writer)."""
    from rosbags.rosbag2.metadata import parse_qos
    ts, ser = cdr
    bag = tmp_path / "ros2bag"
    with Rosbag2Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {}
        for topic in ("/scenario", "/odom"):
            q = parse_qos(qosmod.dump_qos([LATCHED if topic == "/scenario" else
                                          qosmod.profile()]))
            conns[topic] = w.add_connection(topic, TYPES[topic], typestore=ts,
                                            offered_qos_profiles=q)
        for i in range(30):
            topic = "/scenario" if i == 0 else "/odom"
            w.write(conns[topic], 1_000_000_000 + i * 20_000_000, bytes(ser(topic, i)))
    mcap_file = next(bag.glob("*.mcap"))
    r = BagReader(mcap_file)
    assert r.complete and r.message_count == 30
    assert r.topics["/scenario"].latched and not r.topics["/odom"].latched
    assert r.topics["/scenario"].msgtype == "density_planner_msgs/msg/Scenario"
    msgs = list(r.decoded())
    assert msgs[0][1].obstacles[0].center.x == 2.5
    assert [m.log_time for m, _ in msgs] == sorted(m.log_time for m, _ in msgs)
