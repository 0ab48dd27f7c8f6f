"""Model and files: bad checkpoints and damaged or foreign MCAP files.

* A risk_estimator process given a missing, truncated, tampered (wrong weights or a
  flipped byte), foreign or other-system checkpoint fails its lifecycle configure with one
  line saying why, stays unconfigured and running, never advertising /estimate_risk (its
  readiness signal); a checkpoint carrying a pickle payload is refused without running
  it.
* ``density-planner bag-eval`` and ``density-planner replay`` on truncated (several cut
  points), corrupted (flipped bytes inside a chunk) and foreign files (not MCAP, empty,
  another profile and encoding, a wrong message type, an undecodable message) finish
  within a timeout, say what is wrong, and use what is readable.

Each node process runs on the test's own ROS domain, each command on the run's domain
(test/ros_domains.py).

test/test_network.py and test/test_bag_io.py cover the same loaders in process; these
tests go through the node processes and the command line.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("density_planner_msgs")
torch = pytest.importorskip("torch")

from bad_input_support import Probe  # noqa: E402

from density_planner_ros.graph.processes import ProcessGroup, node_command, ros_env  # noqa: E402
from density_planner_ros.nodes.lifecycle_manager import LifecycleClient  # noqa: E402
from density_planner_ros.resources import share_path  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
BAG = ROOT / "bags" / "car_demo.mcap"
CLI = [sys.executable, "-m", "density_planner_ros.cli"]
TIMEOUT = 120.0


# ======================================================================= checkpoints
class _Exploit:
    """Unpickling this would create the marker file."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def _checkpoint(kind: str, tmp: Path) -> tuple[Path, str]:
    """(file, system of the node) of each bad checkpoint."""
    good_path = share_path("models", "car_trajectory.pt")
    good = good_path.read_bytes()
    path = tmp / f"{kind}.pt"
    if kind == "missing":
        return path, "car"
    if kind == "truncated":
        path.write_bytes(good[: len(good) // 2])
    elif kind == "tampered weights":
        payload = torch.load(good_path, weights_only=True)
        key = next(k for k in payload["state_dict"] if k.endswith("weight"))
        payload["state_dict"][key] = torch.zeros(3, 3)
        torch.save(payload, path)
    elif kind == "flipped byte":
        import zipfile
        with zipfile.ZipFile(good_path) as zf:
            big = max(zf.infolist(), key=lambda i: i.file_size)
        data = bytearray(good)
        data[big.header_offset + 200 + big.file_size // 2] ^= 0x40   # inside its weights
        path.write_bytes(bytes(data))
    elif kind == "foreign file":
        path.write_bytes(b"this is not a checkpoint\n" * 40)
    elif kind == "other system":
        return good_path, "hovercraft"
    elif kind == "pickle payload":
        torch.save({"format": "density_planner_ros/checkpoint", "payload":
                    _Exploit(tmp / "pwned")}, path)
    return path, "car"


CHECKPOINTS = [("missing", "does not exist"), ("truncated", "damaged"),
               ("tampered weights", "mismatched weights"), ("flipped byte", "CRC-32"),
               ("foreign file", "not a checkpoint"),
               ("other system", "trained for system 'car', not 'hovercraft'"),
               ("pickle payload", "pickled objects")]


@pytest.fixture(scope="module")
def bad_checkpoint_nodes(tmp_path_factory, ros_domains):
    """Every bad checkpoint's risk_estimator, all started at once (each in a namespace of
    its own on one domain: the checkpoint is read only at start, so one process per file),
    taken through configure; per kind what the node said and did."""
    tmp = tmp_path_factory.mktemp("bad_checkpoints")
    out: dict[str, dict] = {}
    with ros_domains.lease() as domain:
        probe = Probe(domain)
        lc = LifecycleClient(probe.node, wait=lambda f, t: probe.spin_until(f.done, t))
        try:
            with ProcessGroup(domain, tmp / "logs") as group:
                procs = {}
                for i, (kind, _) in enumerate(CHECKPOINTS):
                    path, system = _checkpoint(kind, tmp)
                    procs[kind] = group.start(f"risk_estimator_{i}", node_command(
                        "risk_estimator", {"system": system, "checkpoint": str(path)},
                        namespace=f"bad{i}"))
                for i, (kind, _) in enumerate(CHECKPOINTS):
                    node = f"/bad{i}/risk_estimator"
                    out[kind] = {"before": lc.state(node, 60.0), "tail": procs[kind].tail(),
                                 "logger": f"bad{i}.risk_estimator"}
                    out[kind]["change"] = lc.change(node, "configure", 60.0)
                    out[kind]["after"] = lc.state(node, 10.0)
                probe.spin_until(lambda: False, 0.5)
                for i, (kind, _) in enumerate(CHECKPOINTS):
                    out[kind]["alive"] = procs[kind].alive()
                    out[kind]["service"] = probe.has_service(f"/bad{i}/estimate_risk")
                    out[kind]["log"] = procs[kind].log.read_text(errors="replace")
        finally:
            probe.close()
    out["pwned"] = (tmp / "pwned").exists()
    return out


@pytest.mark.parametrize("kind,keyword", CHECKPOINTS, ids=[c[0] for c in CHECKPOINTS])
def test_bad_checkpoint_fails_configure_and_the_node_stays_unconfigured(bad_checkpoint_nodes,
                                                                         kind, keyword):
    """The lifecycle transition configure loads the checkpoint: it fails with one logged
    line, the node stays unconfigured and keeps running, /estimate_risk never appears."""
    node = bad_checkpoint_nodes[kind]
    assert node["before"] == "unconfigured", node["tail"]
    ok, why = node["change"]
    assert not ok and "now unconfigured" in why, why
    assert node["after"] == "unconfigured"
    assert node["alive"], "the node exited instead of staying unconfigured"
    assert not node["service"], "/estimate_risk appeared"
    log = node["log"]
    lines = [ln for ln in log.splitlines() if "configure failed" in ln]
    assert len(lines) == 1 and keyword in lines[0], log
    assert "staying unconfigured" in lines[0] and f"[{node['logger']}]" in lines[0]
    assert "Traceback" not in log, log
    assert not bad_checkpoint_nodes["pwned"], "the pickle payload ran"


# ======================================================================= MCAP files
def _run(args: list[str]) -> subprocess.CompletedProcess:
    # the run's domain (test/conftest.py session_domain), localhost discovery, one BLAS thread
    env = ros_env(int(os.environ["ROS_DOMAIN_ID"]))
    t0 = time.monotonic()
    out = subprocess.run(CLI + args, capture_output=True, text=True, timeout=TIMEOUT,
                         env=env, cwd=ROOT)
    out.elapsed = time.monotonic() - t0
    return out


def _bag_eval(path: Path, tmp: Path) -> subprocess.CompletedProcess:
    return _run(["bag-eval", str(path), "--json", "--quiet", "--out", str(tmp / "eval")])


def _replay(path: Path) -> subprocess.CompletedProcess:
    return _run(["replay", str(path), "--rate", "50", "--delay", "0", "--json"])


def _json(out: subprocess.CompletedProcess) -> dict:
    start = out.stdout.index("{")
    return json.loads(out.stdout[start:])


@pytest.fixture(scope="module")
def full_bag():
    """The shipped car run, and where the chunks holding its /scenario and its first plan
    end: cuts and damage after them leave the obstacles and a plan readable (however the
    recording laid out its chunks)."""
    from mcap.reader import make_reader

    from density_planner_ros.bag.reader import BagReader
    r = BagReader(BAG)
    assert r.complete
    with BAG.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        first_at = {topic: next(m.log_time for _, _, m in reader.iter_messages(topics=[topic]))
                    for topic in ("/scenario", "/reference_trajectory")}
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)

    def holding(t: int) -> int:
        return next(i for i, c in enumerate(chunks) if c.message_end_time >= t)

    def end(i: int) -> int:
        return chunks[i].chunk_start_offset + chunks[i].chunk_length

    first = holding(first_at["/scenario"])
    plan = max(first, holding(first_at["/reference_trajectory"]))
    later = max(chunks[first + 1:], key=lambda c: c.chunk_length)   # the biggest one after it
    return {"bytes": BAG.read_bytes(), "messages": r.message_count,
            "scenario_end": end(first), "plan_end": end(plan),
            "later_chunk_middle": later.chunk_start_offset + later.chunk_length // 2}


@pytest.mark.parametrize("fraction", [0.05, 0.5, 0.95])
def test_truncated_bag_is_evaluated_and_replayed_as_far_as_it_is_readable(tmp_path, full_bag,
                                                                          fraction):
    """Cut at a fraction of what follows the chunk of the first plan (and the /scenario)."""
    data, start = full_bag["bytes"], full_bag["plan_end"]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: start + int((len(data) - start) * fraction)])
    ev = _bag_eval(cut, tmp_path)
    assert ev.returncode in (0, 3), ev.stderr          # 3: some plan disagrees
    info = _json(ev)["bag_info"]
    assert not info["complete"] and "truncated" in info["problem"]
    assert 0 < info["messages_read"] < full_bag["messages"]
    assert len(_json(ev)["plans"]) >= 1                # what was readable was used
    rp = _replay(cut)
    assert rp.returncode == 0, rp.stderr
    stats = _json(rp)
    assert not stats["bag_complete"] and "truncated" in stats["bag_problem"]
    assert 0 < stats["published"] <= full_bag["messages"]
    if fraction < 0.9:         # (cut at 95% only the summary at the end of the file is lost)
        assert stats["published"] < full_bag["messages"]
    assert "cut short or damaged" in rp.stderr        # the warning in the log


def test_bag_cut_before_its_scenario_is_refused_with_one_line(tmp_path, full_bag):
    """Without /scenario the obstacles are unknown: bag-eval says so and why, exit 2."""
    cut = tmp_path / "early.mcap"
    cut.write_bytes(full_bag["bytes"][: full_bag["scenario_end"] // 2])
    ev = _bag_eval(cut, tmp_path)
    assert ev.returncode == 2 and "Traceback" not in ev.stderr, ev.stderr
    line = ev.stderr.strip().splitlines()[-1]
    assert "no /scenario message" in line and "cut short or damaged" in line, line


def test_bag_cut_inside_its_header_is_refused_with_one_line(tmp_path, full_bag):
    cut = tmp_path / "header.mcap"
    cut.write_bytes(full_bag["bytes"][:20])
    for out in (_bag_eval(cut, tmp_path), _replay(cut)):
        assert out.returncode == 2
        err = out.stderr.strip().splitlines()
        assert "no MCAP header" in err[-1] and "Traceback" not in out.stderr, out.stderr


def test_corrupted_chunk_is_reported_and_skipped(tmp_path, full_bag):
    data = bytearray(full_bag["bytes"])
    mid = full_bag["later_chunk_middle"]                 # inside a chunk after /scenario
    for i in range(mid, mid + 64):
        data[i] ^= 0xA5
    bad = tmp_path / "corrupt.mcap"
    bad.write_bytes(bytes(data))
    ev = _bag_eval(bad, tmp_path)
    assert ev.returncode in (0, 3), ev.stderr
    report = _json(ev)
    info = report["bag_info"]
    # zstd's own frame check or the chunk's CRC catches it, whichever sees it first (where
    # the flipped bytes land in the compressed chunk decides which)
    problem = info["problem"]
    assert not info["complete"] and "corrupt chunk" in problem, info
    assert "CRC" in problem or "decompression" in problem, info
    assert 0 < info["messages_read"] < full_bag["messages"]
    assert len(report["plans"]) >= 1 and report["run"]["odom_messages"] > 0
    rp = _replay(bad)
    assert rp.returncode == 0, rp.stderr
    stats = _json(rp)
    assert not stats["bag_complete"] and "corrupt chunk" in stats["bag_problem"]
    assert 0 < stats["published"] < full_bag["messages"]


@pytest.mark.parametrize("content,keyword", [
    (b"hello, this is a text file\n" * 100, "not an MCAP file (bad magic)"),
    (b"", "shorter than the magic"),
    (b"PK\x03\x04" + bytes(200), "not an MCAP file"),
], ids=["text file", "empty file", "zip file"])
def test_non_mcap_file_is_refused_with_one_line(tmp_path, content, keyword):
    path = tmp_path / "foreign.mcap"
    path.write_bytes(content)
    for out in (_bag_eval(path, tmp_path), _replay(path)):
        assert out.returncode == 2, (out.returncode, out.stderr)
        assert out.stderr.strip().count("\n") == 0 and keyword in out.stderr, out.stderr
        assert out.elapsed < TIMEOUT


def test_mcap_of_another_profile_and_encoding_is_refused_or_skipped(tmp_path):
    from mcap.writer import Writer
    path = tmp_path / "json.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="some other tool")
        sid = w.register_schema(name="Foo", encoding="jsonschema", data=b'{"type": "object"}')
        cids = [w.register_channel(topic=t, message_encoding="json", schema_id=sid)
                for t in ("/scenario", "/odom")]
        for i in range(20):
            w.add_message(channel_id=cids[min(i, 1)], log_time=i * 10**8, publish_time=i * 10**8,
                          data=json.dumps({"i": i}).encode())
        w.finish()
    ev = _bag_eval(path, tmp_path)
    assert ev.returncode == 2
    assert "no /scenario message" in ev.stderr and "'Foo'" in ev.stderr, ev.stderr
    rp = _replay(path)
    assert rp.returncode == 0, rp.stderr
    stats = _json(rp)
    assert stats["published"] == 0
    assert all("encoding 'json'" in why for why in stats["skipped_topics"].values())
    assert set(stats["skipped_topics"]) == {"/scenario", "/odom"}


def _world_bag(path: Path, odom_payloads: list[bytes | None]) -> None:
    """A ROS 2 bag with the default car world on /scenario and /odom messages (None: a
    well-formed Odometry, bytes: those bytes as the CDR payload)."""
    from rclpy.serialization import serialize_message

    from density_planner_ros.bag.writer import BagWriter
    from density_planner_ros.core.model.config import load_system_config
    from density_planner_ros.core.world.demo_worlds import default_world_path, load_world
    from density_planner_ros.nodes import conversions as cv
    cfg = load_system_config("car")
    w = BagWriter(path, overwrite=True)
    t = 1_700_000_000 * 10**9
    w.write_message("/scenario", cv.world_to_msg(load_world(default_world_path("car"))), t)
    w.add_topic("/odom", "nav_msgs/msg/Odometry")
    for i, payload in enumerate(odom_payloads):
        data = payload if payload is not None else serialize_message(
            cv.state_to_odometry(cfg, [0.01 * i, 0.0, 0.0]))
        w.write("/odom", data, t + (i + 1) * 20_000_000)
    w.close()


def test_wrong_message_type_on_a_topic_is_named(tmp_path):
    from std_msgs.msg import String

    from density_planner_ros.bag.writer import BagWriter
    path = tmp_path / "wrongtype.mcap"
    w = BagWriter(path, overwrite=True)
    for i in range(10):
        w.write_message("/scenario" if i == 0 else "/odom", String(data=f"x{i}"),
                        10**18 + i * 10**8)
    w.close()
    ev = _bag_eval(path, tmp_path)
    assert ev.returncode == 2
    assert "/scenario has type 'std_msgs/msg/String'" in ev.stderr, ev.stderr


def test_undecodable_message_is_skipped_and_counted(tmp_path):
    path = tmp_path / "garbage.mcap"
    _world_bag(path, [None, None, b"\x00\x01\x00\x00\xff", None, None])
    ev = _bag_eval(path, tmp_path)
    assert ev.returncode == 0, ev.stderr
    report = _json(ev)
    info = report["bag_info"]
    assert info["undecodable"] == 1 and info["messages_read"] == 5, info
    assert info["first_decode_error"].startswith("/odom: ")
    assert report["run"]["odom_messages"] == 4


# ======================================================================= malformed events
MALFORMED_EVENTS = ["[1, 2]", '"x"', "3", "null", '{"event": "executing", "segments": 2}',
                    '{"event": "executing", "plan_id": "seven"}',
                    '{"event": "continued", "plan_id": 3, "segments": true}',
                    '{"event": "goal_reached", "sim_time": "soon"}',
                    '{"event": "segment_start", "plan_id": 1, "estimate": ["a", 0, 0]}',
                    '{"plan_id": 4}', '{"event": ', "[" * 100_000]


def _events_bag(path: Path, extra_events: list[str]) -> dict:
    """The shipped run's /scenario and /odom rewritten with the project's writer, its
    /sim_events as JSON text in std_msgs/String (the format before typed SimEvents: a
    bag recorded with typed events is converted) plus ``extra_events``; returns what its good
    events say."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from density_planner_ros.bag.reader import BagReader
    from density_planner_ros.bag.writer import BagWriter
    from density_planner_ros.analysis.bag_eval import parse_sim_event
    from density_planner_ros.core.model.config import load_system_config
    src = BagReader(BAG)
    config = load_system_config("car")
    keep = ("/scenario", "/odom", "/tf_static")   # /odom is in odom: map -> odom with it
    good = []
    for raw, msg in src.decoded(["/sim_events"]):
        ev = json.loads(msg.data) if hasattr(msg, "data") else parse_sim_event(msg, config)[0]
        good.append((raw, ev))
    with BagWriter(path, overwrite=True) as w:
        for t in keep:
            info = src.topics[t]
            w.add_topic(t, info.msgtype, qos=info.qos_text, definition=info.definition)
        w.add_topic("/sim_events", "std_msgs/msg/String", qos=src.topics["/sim_events"].qos_text)
        for m in src.messages(keep):
            w.write(m.topic, m.data, m.log_time, m.publish_time, m.sequence)
        for raw, ev in good:
            w.write("/sim_events", serialize_message(String(data=json.dumps(ev))), raw.log_time)
        for i, text in enumerate(extra_events):
            w.write("/sim_events", serialize_message(String(data=text)),
                    src.start_time + 1000 + i)
    evs = [e for _, e in good]
    return {"executed": sum(e["event"] in ("executing", "continued") for e in evs),
            "outcome": next((e["event"] for e in evs
                             if e["event"] in ("goal_reached", "collision")), "unfinished")}


def _typed_events_bag(path: Path) -> list:
    """The shipped run's /scenario and /odom with typed /sim_events (density_planner_msgs/
    SimEvent): an executing event, the goal, and malformed events between them."""
    import math

    from density_planner_msgs.msg import SimEvent
    from density_planner_ros.bag.reader import BagReader
    from density_planner_ros.bag.writer import BagWriter
    from density_planner_ros.core.model.config import load_system_config
    from density_planner_ros.core.model.uncertainty import InitialUncertainty
    from density_planner_ros.nodes import conversions as cv
    cfg = load_system_config("car")
    src = BagReader(BAG)

    def ev(**kw):
        return SimEvent(**kw)
    hold_nan = ev(event=SimEvent.HOLDING, hold_id=1, estimate_id=9)
    hold_nan.estimate = cv.state_to_odometry(cfg, [0.0, 0.0, 0.0],
                                             InitialUncertainty.from_config(cfg))
    hold_nan.estimate.pose.pose.position.y = math.nan
    bad = [ev(), ev(event=99), ev(event=SimEvent.HOLDING, hold_id=1, estimate_id=0),
           hold_nan, ev(event=SimEvent.EXECUTING, plan_id=0, segments=1),
           ev(event=SimEvent.GOAL_REACHED, sim_time=math.inf)]
    good = [ev(event=SimEvent.EXECUTING, hold_id=1, plan_id=5, planned_from=9, segments=1,
               plan_segments=1),
            ev(event=SimEvent.GOAL_REACHED, hold_id=1, sim_time=9.5, distance=0.2)]
    keep = ("/scenario", "/odom", "/tf_static")   # /odom is in odom: map -> odom with it
    with BagWriter(path, overwrite=True) as w:
        for t in keep:
            info = src.topics[t]
            w.add_topic(t, info.msgtype, qos=info.qos_text, definition=info.definition)
        for m in src.messages(keep):
            w.write(m.topic, m.data, m.log_time, m.publish_time, m.sequence)
        t0 = src.start_time
        for i, msg in enumerate([good[0]] + bad + [good[1]]):
            w.write_message("/sim_events", msg, t0 + 1000 + i)
    return bad


def test_bag_eval_skips_malformed_sim_events_with_one_warning(tmp_path):
    """A valid bag whose /sim_events hold non-object JSON ([1, 2], "x", 3), an executing
    event without plan_id and other unusable events: each is skipped and counted, one
    warning line says so, the good events are used; no traceback (it was a TypeError)."""
    path = tmp_path / "events.mcap"
    good = _events_bag(path, MALFORMED_EVENTS)
    ev = _bag_eval(path, tmp_path)
    assert ev.returncode == 0 and "Traceback" not in ev.stderr, ev.stderr
    warnings = [ln for ln in ev.stderr.splitlines() if "warning" in ln]
    assert len(warnings) == 1 and ev.stderr.strip() == warnings[0], ev.stderr
    assert f"skipped {len(MALFORMED_EVENTS)} malformed /sim_events messages" in warnings[0]
    report = _json(ev)
    assert report["bag_info"]["bad_events"] == len(MALFORMED_EVENTS)
    assert "not an object" in report["bag_info"]["first_bad_event"]
    assert report["run"]["outcome"] == good["outcome"] != "unfinished"
    assert report["run"]["executed_plans"] == good["executed"] > 0
    text = _run(["bag-eval", str(path), "--quiet", "--out", str(tmp_path / "eval2")])
    assert text.returncode == 0, text.stderr
    assert f"skipped {len(MALFORMED_EVENTS)} malformed /sim_events" in text.stdout.splitlines()[0]


def test_bag_eval_skips_malformed_typed_sim_events(tmp_path):
    """The same with typed events: an unknown constant (0, 99), a hold without an
    estimate_id or with a NaN pose, an executing event without a plan, a goal at an
    infinite time are skipped and counted with one warning; the good ones are used."""
    path = tmp_path / "typed.mcap"
    bad = _typed_events_bag(path)
    ev = _bag_eval(path, tmp_path)
    assert ev.returncode == 0 and "Traceback" not in ev.stderr, ev.stderr
    warnings = [ln for ln in ev.stderr.splitlines() if "warning" in ln]
    assert len(warnings) == 1 and f"skipped {len(bad)} malformed /sim_events" in warnings[0]
    report = _json(ev)
    assert report["bag_info"]["bad_events"] == len(bad)
    assert "unknown event constant 0" in report["bag_info"]["first_bad_event"]
    assert report["run"]["outcome"] == "goal_reached" and report["run"]["sim_time_s"] == 9.5
    assert report["run"]["executed_plans"] == 1


def test_bag_eval_refuses_an_output_file_before_evaluating(tmp_path):
    """--out naming an existing file (or a path under one) is refused at once with one line,
    exit 2: no plan is evaluated first (it failed only after the whole evaluation)."""
    out_file = tmp_path / "not_a_dir"
    out_file.write_text("keep me\n")
    for out in (out_file, out_file / "sub"):
        res = _run(["bag-eval", str(BAG), "--out", str(out)])   # not quiet: progress lines
        assert res.returncode == 2 and res.stdout == "", (res.stdout, res.stderr)
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and "is a file, not a directory" in lines[0], res.stderr
    assert out_file.read_text() == "keep me\n"


@pytest.mark.parametrize("flag,value,keyword", [
    ("--rtol", "nan", "--rtol must be a finite number"),
    ("--atol", "-1", "--atol must be a finite number >= 0"),
    ("--samples", "10000000000", "--samples must be in 10..10_000_000"),
])
def test_bag_eval_refuses_bad_numeric_flags_with_one_line(tmp_path, flag, value, keyword):
    res = _run(["bag-eval", str(BAG), flag, value, "--out", str(tmp_path / "eval")])
    assert res.returncode == 2 and res.stdout == "", res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and keyword in lines[0], res.stderr


@pytest.mark.parametrize("args,keyword", [
    (["--start", "inf"], "--start must be a finite number"),
    (["--duration", "inf"], "--duration must be a finite number"),
    (["--start", "1e300"], "beyond the limit"),
    (["--start", "nan"], "--start must be a finite number"),
    (["--start", "END+1"], "beyond the end of the bag"),
    (["--duration", "1e10"], "beyond the limit"),
    (["--rate", "inf"], "--rate must be a finite number"),
    (["--rate", "1e-300"], "--rate must be in"),
    (["--delay", "inf"], "--delay must be a finite number"),
    (["--linger", "nan"], "--linger must be a finite number"),
    (["--wait-for-subscribers", "inf"], "--wait-for-subscribers must be a finite number"),
], ids=lambda v: " ".join(v) if isinstance(v, list) else None)
def test_replay_refuses_non_finite_and_absurd_times_with_one_line(args, keyword):
    """replay --start inf (and --duration inf, --start 1e300) was an OverflowError
    traceback; --start past the bag's end (10.4 s) a run with nothing to play; --delay inf
    a hang. Each is exit 2, one line on stderr, nothing on stdout."""
    args = [str(_bag_seconds() + 1) if a == "END+1" else a for a in args]
    res = _run(["replay", str(BAG), "--delay", "0", "--json", *args])
    assert res.returncode == 2 and res.stdout == "", (res.stdout, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and keyword in lines[0] and "Traceback" not in res.stderr, \
        res.stderr


def _bag_seconds() -> float:
    """The shipped bag's span [s], from its own statistics (mcap library)."""
    from mcap.reader import make_reader
    with open(BAG, "rb") as fh:
        st = make_reader(fh).get_summary().statistics
    return (st.message_end_time - st.message_start_time) * 1e-9


def test_replay_duration_past_the_end_plays_to_the_end():
    res = _run(["replay", str(BAG), "--rate", "50", "--delay", "0", "--json", "--start",
                f"{_bag_seconds() - 0.4:.3f}", "--duration", "1000"])
    assert res.returncode == 0, res.stderr
    stats = _json(res)
    assert stats["published"] > 0 and stats["bag_s"] <= 0.5
