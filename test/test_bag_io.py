"""The MCAP layer (density_planner_ros.bag) without a ROS graph: schema text, QoS metadata,
writer layout, reading complete and cut-short files, repair, and interoperability with
rosbags (rosbag2 reader/writer) and mcap_ros2 (decoding from the file's schema text only)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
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
            return M[topic](header=header(i), plan_id=1000 + i, planned_from=i, system="car",
                            dt=0.02, steps_per_segment=2, state_dim=3, control_dim=2,
                            states=np.arange(9, dtype=float) + i, controls=np.ones(2))
        if topic == "/risk_report":
            Seg = ts.types["density_planner_msgs/msg/SegmentRisk"]
            return M[topic](header=header(i), plan_id=1000 + i, valid=True, reason="",
                            invalid_segment=-1, invalid_kind="", safe=True, threshold=1e-4,
                            total_risk=1e-6 * i, std_error=1e-7, total_risk_upper=2e-6 * i,
                            collision_probability=5e-7 * i,
                            collision_probability_upper=1e-6 * i, confidence=0.95,
                            model_margin=0.005, excluded_mass=1.7e-6, unknown_mass=0.0,
                            bound="normal", estimator="importance/network", samples=1000,
                            samples_used=1232, compute_time=0.01,
                            segments=[Seg(index=0, risk=1e-6 * i, std_error=1e-7,
                                          risk_upper=2e-6 * i, prefix_upper=2e-6 * i,
                                          collision_probability=5e-7 * i,
                                          collision_probability_upper=1e-6 * i,
                                          per_step=np.full(2, 1e-7), safe=True,
                                          compute_time=0.01)])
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


# ----------------------------------------------------------------- damaged in the middle
# bag-repair once stopped at the first bad record (one flipped message-index length
# left 73 of 553 messages, one bad chunk length dropped every later chunk). Byte edits on the
# shipped bag, repaired by the CLI in a subprocess, read back with independent readers.
SHIPPED_BAG = ROOT / "bags" / "car_demo.mcap"


def _top_records(data: bytes) -> list[tuple[int, int, int]]:
    """(offset, opcode, length) of every top-level record of an intact file."""
    import struct
    out, pos = [], 8
    while True:
        op, ln = struct.unpack_from("<BQ", data, pos)
        out.append((pos, op, ln))
        if op == 0x02:           # footer
            return out
        pos += 9 + ln


def _chunk_messages(data: bytes, offset: int) -> set[tuple[int, int, bytes]]:
    """(channel, log time, payload) of the messages in the chunk at ``offset`` (mcap lib)."""
    import io
    import struct

    from mcap.records import Message
    from mcap.stream_reader import StreamReader, breakup_chunk
    (ln,) = struct.unpack_from("<Q", data, offset + 1)
    rec = next(iter(StreamReader(io.BytesIO(data[offset:offset + 9 + ln]), skip_magic=True,
                                 emit_chunks=True).records))
    return {(m.channel_id, m.log_time, bytes(m.data)) for m in breakup_chunk(rec)
            if isinstance(m, Message)}


def _chunk_definitions(data: bytes, offset: int) -> tuple[set[str], set[int]]:
    """Topics whose Channel record, and ids of the Schema records, written inside the chunk
    at ``offset`` (mcap lib)."""
    import io
    import struct

    from mcap.records import Channel, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk
    (ln,) = struct.unpack_from("<Q", data, offset + 1)
    rec = next(iter(StreamReader(io.BytesIO(data[offset:offset + 9 + ln]), skip_magic=True,
                                 emit_chunks=True).records))
    recs = list(breakup_chunk(rec))
    return ({c.topic for c in recs if isinstance(c, Channel)},
            {c.id for c in recs if isinstance(c, Schema)})


def _independent_messages(path: Path) -> set[tuple[str, int, bytes]]:
    """(topic, log time, payload) read by the mcap library (seeking reader, summary), after
    checking that mcap_ros2 decodes every one from the file's schemas and that rosbags
    counts the same number."""
    with open(path, "rb") as fh:
        got = {(ch.topic, m.log_time, bytes(m.data))
               for _, ch, m in make_reader(fh).iter_messages()}
    with open(path, "rb") as fh:
        decoded = make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages()
        assert sum(1 for *_, msg in decoded if msg is not None) == len(got)
    mr = McapReader(path)
    mr.open()
    try:
        assert mr.metadata.message_count == len(got)
    finally:
        mr.close()
    return got


def _cli_repair(src: Path, dst: Path) -> dict:
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-m", "density_planner_ros.cli", "bag-repair",
                          str(src), str(dst), "--json"], capture_output=True, text=True,
                         timeout=120, cwd=ROOT)
    assert out.returncode == 0 and "Traceback" not in out.stderr, out.stderr
    return json.loads(out.stdout)


@pytest.fixture(scope="module")
def shipped():
    data = SHIPPED_BAG.read_bytes()
    recs = _top_records(data)
    chunks = [p for p, op, _ in recs if op == 0x06]
    data_end = next(p + 9 + ln for p, op, ln in recs if op == 0x0F)
    with open(SHIPPED_BAG, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        topics = {c.id: c.topic for c in summary.channels.values()}
        msgs = {(ch.topic, m.log_time, bytes(m.data)) for _, ch, m in reader.iter_messages()}
    # every message distinct, as many as the file's own statistics count
    assert len(msgs) == summary.statistics.message_count > 100 and len(chunks) >= 5
    return {"data": data, "records": recs, "chunks": chunks, "data_end": data_end,
            "messages": msgs, "topics": topics, "count": len(msgs),
            "schema_of": {c.topic: c.schema_id for c in summary.channels.values()}}


def _damaged(shipped, tmp_path: Path, at: int, new_length: int, summary: bool,
             flip: tuple[int, int] | None = None) -> Path:
    """The shipped bag with the length field of the record at ``at`` replaced (and bytes
    ``flip`` = [start, stop) inverted); without its summary section (cut after the data end,
    as a recorder killed there leaves it) unless ``summary``."""
    import struct
    data = bytearray(shipped["data"])
    struct.pack_into("<Q", data, at + 1, new_length)
    if flip:
        for i in range(*flip):
            data[i] ^= 0xA5
    path = tmp_path / "damaged.mcap"
    path.write_bytes(bytes(data if summary else data[:shipped["data_end"]]))
    return path


@pytest.mark.parametrize("summary", [True, False], ids=["with summary", "without summary"])
def test_bag_repair_reads_past_a_damaged_message_index_length(tmp_path, shipped, summary):
    """One bit flipped high in the first message index's length (the record then reaches
    beyond the end of the file): every message comes back, the damage is named."""
    at, _, ln = next(r for r in shipped["records"] if r[1] == 0x07)
    bad = _damaged(shipped, tmp_path, at, ln ^ (1 << 40), summary)
    rep = _cli_repair(bad, tmp_path / "fixed.mcap")
    assert rep["messages"] == shipped["count"] and rep["skipped_chunks"] == 0, rep
    assert _independent_messages(tmp_path / "fixed.mcap") == shipped["messages"]
    lines = rep["skipped"] + rep["recovered"]
    assert len(lines) == 1 and f"MESSAGE_INDEX record at byte {at}" in lines[0], lines
    assert rep["used_chunk_index"] == summary and not rep["was_complete"]


@pytest.mark.parametrize("summary", [True, False], ids=["with summary", "without summary"])
@pytest.mark.parametrize("change", [1 << 40, -8, 4096], ids=["beyond the file", "shorter",
                                                              "longer"])
def test_bag_repair_reads_past_a_damaged_chunk_length(tmp_path, shipped, summary, change):
    """A later chunk's length field damaged: its own fields (and with a summary the chunk
    index) say where it ends and its CRC proves the content, so nothing is lost; no later
    chunk is dropped."""
    at = shipped["chunks"][3]
    ln = next(r[2] for r in shipped["records"] if r[0] == at)
    bad = _damaged(shipped, tmp_path, at, ln ^ change if change > 4096 else ln + change,
                   summary)
    rep = _cli_repair(bad, tmp_path / "fixed.mcap")
    assert rep["messages"] == shipped["count"] and rep["chunks_read"] == len(shipped["chunks"]), rep
    assert _independent_messages(tmp_path / "fixed.mcap") == shipped["messages"]
    assert rep["skipped"] == [] and len(rep["recovered"]) == 1, rep
    assert f"at byte {at}" in rep["recovered"][0] and "damaged" in rep["recovered"][0]


@pytest.mark.parametrize("summary", [True, False], ids=["with summary", "without summary"])
def test_bag_repair_loses_only_the_damaged_chunk(tmp_path, shipped, summary):
    """A later chunk with a damaged length and flipped bytes inside (its CRC fails): exactly
    that chunk's messages are lost, every later chunk comes back, one line says why."""
    at = shipped["chunks"][3]
    ln = next(r[2] for r in shipped["records"] if r[0] == at)
    lost = {(shipped["topics"][c], t, d) for c, t, d in _chunk_messages(shipped["data"], at)}
    assert 0 < len(lost) < shipped["count"]
    bad = _damaged(shipped, tmp_path, at, ln ^ (1 << 40), summary,
                   flip=(at + ln // 2, at + ln // 2 + 16))
    rep = _cli_repair(bad, tmp_path / "fixed.mcap")
    # without a summary, a channel or schema first written inside the lost chunk is known
    # nowhere else: its later messages cannot be given a topic or a type, and are counted
    # as orphans (kept, they would make the file undecodable)
    lost_topics, lost_schemas = _chunk_definitions(shipped["data"], at)
    gone = set() if summary else {m for m in shipped["messages"] - lost
                                  if m[0] in lost_topics or shipped["schema_of"][m[0]]
                                  in lost_schemas}
    assert rep["orphan_messages"] == len(gone), rep
    assert rep["messages"] == shipped["count"] - len(lost) - len(gone), rep
    assert _independent_messages(tmp_path / "fixed.mcap") == shipped["messages"] - lost - gone
    assert rep["skipped_chunks"] == 1 and len(rep["skipped"]) == 1, rep
    assert rep["skipped"][0].startswith(f"corrupt chunk at byte {at} skipped") and \
        "CRC" in rep["skipped"][0]
    assert rep["chunks_read"] == len(shipped["chunks"]) - 1
    text = _repair_text(bad, tmp_path / "fixed2.mcap")
    assert "skipped 1 damaged chunks" in text[0] and text[1].startswith("  skipped: corrupt "
                                                                       f"chunk at byte {at}")


def _repair_text(src: Path, dst: Path) -> list[str]:
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-m", "density_planner_ros.cli", "bag-repair",
                          str(src), str(dst)], capture_output=True, text=True, timeout=120,
                         cwd=ROOT)
    assert out.returncode == 0, out.stderr
    return out.stdout.splitlines()


def test_bag_reader_reads_every_chunk_around_a_damaged_one(tmp_path, shipped):
    """The project's reader (bag-info, bag-eval, replay): with a damaged chunk length and no
    summary it used to stop there (154 of 553 in the bag of the time); now it reads on."""
    at = shipped["chunks"][3]
    ln = next(r[2] for r in shipped["records"] if r[0] == at)
    bad = _damaged(shipped, tmp_path, at, ln ^ (1 << 40), summary=False)
    r = BagReader(bad)
    assert not r.complete and r.message_count == shipped["count"], r.info()
    assert {(m.topic, m.log_time, m.data) for m in r.messages()} == shipped["messages"]
    assert "damaged length" in r.info()["problem"]


def _flip_bytes(shipped, tmp_path: Path, seed: int = 0) -> tuple[Path, list[int]]:
    """The shipped bag with 10 random bytes flipped (seeded): 2 each in chunks 3, 7 and 9,
    in a message index and in the summary section. Returns the file and the damaged chunks'
    offsets."""
    data = bytearray(shipped["data"])
    recs = shipped["records"]
    chunks = [(p, ln) for p, op, ln in recs if op == 0x06]
    indexes = [(p, ln) for p, op, ln in recs if op == 0x07]
    footer = next(p for p, op, _ in recs if op == 0x02)
    end = shipped["data_end"]
    regions = [chunks[3], chunks[7], chunks[9], indexes[len(indexes) // 2],
               (end - 9, footer - end)]
    rng = np.random.default_rng(seed)
    for at, ln in regions:
        for _ in range(2):
            data[int(at + 9 + rng.integers(0, ln))] ^= int(rng.integers(1, 256))
    path = tmp_path / "flipped.mcap"
    path.write_bytes(bytes(data))
    return path, [chunks[i][0] for i in (3, 7, 9)]


def test_bag_repair_keeps_every_message_the_reader_decodes_after_ten_flipped_bytes(
        tmp_path, shipped):
    """A recorded run with 10 flipped bytes (chunks 3, 7, 9, a message index, the summary):
    channels first defined in a lost chunk are defined again in the summary, so their
    messages in intact chunks are decodable -- repair keeps each one the project's reader
    decodes (the same messages, read back by independent readers) and says, chunk by chunk,
    what was lost; bag info and bag-eval read the same and say the same."""
    bad, damaged = _flip_bytes(shipped, tmp_path)
    reader = BagReader(bad)
    decoded = {(raw.topic, raw.log_time, raw.data) for raw, _ in reader.decoded()}
    lost = {at: {(shipped["topics"][c], t, d) for c, t, d in
                 _chunk_messages(shipped["data"], at)} for at in damaged}
    # the reader decodes exactly what the intact chunks hold (mcap lib on the original)
    assert decoded == shipped["messages"] - set().union(*lost.values())
    defined_in_lost = set().union(*(_chunk_definitions(shipped["data"], at)[0]
                                    for at in damaged))
    assert {m[0] for m in decoded} & defined_in_lost, "no channel defined in a lost chunk"

    rep = _cli_repair(bad, tmp_path / "fixed.mcap")
    assert rep["messages"] == len(decoded) and rep["orphan_messages"] == 0, rep
    assert _independent_messages(tmp_path / "fixed.mcap") == decoded
    assert rep["skipped_chunks"] == 3 and not rep["used_chunk_index"], rep
    assert any("summary section fails" in r for r in rep["recovered"]), rep
    # what was lost: each damaged chunk's messages, counted as the original file holds them
    chunk_lines, others = rep["lost"][:3], rep["lost"][3:]
    # (a flip in the summary hit the text of a schema whose channel is left without
    # messages: that channel is not written, and said so)
    assert all(o.startswith("no messages, not written") and "damaged" in o
               for o in others), others
    for at, line in zip(damaged, chunk_lines):
        assert line.startswith(f"the chunk at byte {at} held {len(lost[at])} messages"), line
        topics = {t for t, _, _ in lost[at]}
        assert all(f"{t}: {sum(1 for m in lost[at] if m[0] == t)}" in line for t in topics)

    info = reader.info()
    assert info["messages"] == len(decoded) and not info["complete"]
    assert all(line in info["problem"] for line in chunk_lines), info["problem"]
    from density_planner_ros.analysis.bag_eval.reading import read_bag
    contents = read_bag(bad, ["safe"])
    assert contents.bag_info["messages_in_file"] == len(decoded)
    assert contents.bag_info["undecodable"] == 0
    assert all(line in contents.bag_info["problem"] for line in chunk_lines)
    safe = {d for t, _, d in decoded if t == "/safe_trajectory"}
    assert len(contents.plans["safe"]) == len(safe) > 0
