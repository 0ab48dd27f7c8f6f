"""The ros2 stand-ins over real DDS: ``density-planner topic echo``,
``bag info``, ``param get|set|list|describe`` and ``replay --clock``.

Each command runs as its own process (``python -m density_planner_ros.cli``, localhost
discovery) against a simulator process, the test's own rclpy node (ros_probe.Probe) or a
bag, each on a domain of its own from the run's pool (test/ros_domains.py); a command that
needs no graph runs on the run's domain. Every failure path must be one line on stderr, no
traceback.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("density_planner_msgs")

from ros_probe import Probe, one_line_error  # noqa: E402

from rcl_interfaces.srv import GetParameters  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from density_planner_msgs.msg import Scenario  # noqa: E402
from density_planner_ros.bag import BagReader, BagWriter  # noqa: E402
from density_planner_ros.bag import qos as qosmod  # noqa: E402
from density_planner_ros.graph.processes import ProcessGroup, node_command, ros_env  # noqa: E402
from density_planner_ros.core.world.demo_worlds import load_world  # noqa: E402
from density_planner_ros.cli.ros2.messages import message_to_dict  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "density_planner_ros.cli"]
T0 = 1_700_000_000_000_000_000


def cli(args: list[str], domain: int | None = None, timeout: float = 120.0,
        env: dict | None = None) -> subprocess.CompletedProcess:
    """The command as its own process on ``domain`` (None: the run's, test/conftest.py)."""
    e = ros_env(int(os.environ["ROS_DOMAIN_ID"]) if domain is None else domain)
    e.update(env or {})
    return subprocess.run(CLI + args, capture_output=True, text=True, timeout=timeout,
                          env=e, cwd=ROOT)


# ======================================================================= a running simulator
@dataclass
class Sim:
    """The running simulator's domain and the test-side node on it."""
    probe: Probe
    domain: int


@pytest.fixture(scope="module")
def sim(tmp_path_factory, ros_domains):
    """One simulator process (car, default world) for the echo and param tests."""
    with ros_domains.lease() as domain:
        group = ProcessGroup(domain, tmp_path_factory.mktemp("sim_logs"))
        proc = group.start("simulator", node_command("simulator", {"system": "car"}))
        probe = Probe(domain, "ros_tools_probe")
        try:
            assert probe.spin_until(lambda: probe.has_service("/simulator/get_parameters"),
                                    90, group), proc.tail()
            yield Sim(probe, domain)
        finally:
            probe.close()
            group.stop()


def test_topic_echo_once_scenario_prints_the_worlds_obstacles(sim):
    world = load_world("car_default")
    want = [{"center": {"x": o.center[0], "y": o.center[1], "z": 0.0}, "radius": o.radius}
            for o in world.obstacles]
    res = cli(["topic", "echo", "--once", "/scenario", "--timeout", "60"], sim.domain)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr
    assert res.stdout.endswith("---\n") and res.stdout.count("---\n") == 1, res.stdout
    doc = yaml.safe_load(res.stdout[:-len("---\n")])
    # ros2 topic echo's layout: every field of the .msg, in its order
    assert list(doc) == list(Scenario.get_fields_and_field_types()), list(doc)
    assert doc["system"] == "car" and doc["header"]["frame_id"] == "map"
    assert doc["obstacles"] == want and len(want) >= 1
    assert doc["goal"] == pytest.approx(list(world.goal))
    print(f"topic echo --once /scenario: {len(res.stdout.splitlines())} YAML lines, "
          f"obstacles {[(o['center']['x'], o['center']['y'], o['radius']) for o in want]}")

    res = cli(["topic", "echo", "--once", "/scenario", "--json", "--timeout", "60"],
              sim.domain)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert len(lines) == 1 and json.loads(lines[0])["obstacles"] == want


def test_topic_echo_field_streams_odometry_as_json_lines(sim):
    res = cli(["topic", "echo", "/odom", "--field", "pose.pose.position", "--json",
               "--timeout", "4"], sim.domain)
    assert res.returncode == 0, res.stderr
    rows = [json.loads(ln) for ln in res.stdout.splitlines()]
    # 25 Hz for what is left of 4 s after discovery
    assert len(rows) >= 5, res.stdout
    assert all(set(r) == {"x", "y", "z"} and all(np.isfinite(list(r.values()))) for r in rows)


# ======================================================================= topic echo: QoS
def test_topic_echo_adapts_qos_to_the_publishers(tmp_path, domain_id):
    """A latched topic published once before echo starts arrives (transient local chosen);
    forced volatile it does not (--once: exit 3, one line); a best-effort stream arrives
    (a reliable request would not match); an absent topic is exit 2, one line."""
    probe = Probe(domain_id, "ros_tools_publisher")
    try:
        latched = probe.node.create_publisher(String, "/latched_text", QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        latched.publish(String(data="published before anyone listened"))
        fast = probe.node.create_publisher(String, "/best_effort_text", QoSProfile(
            depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
        stop = [False]
        count = [0]

        def tick():
            count[0] += 1
            fast.publish(String(data=f"tick {count[0]}"))
        probe.node.create_timer(0.02, tick)

        def run(args):
            proc = subprocess.Popen(CLI + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    text=True, env=ros_env(domain_id), cwd=ROOT)
            try:
                while proc.poll() is None and not stop[0]:
                    probe.spin_for(0.05)      # keep our publishers and timer alive
                out, err = proc.communicate(timeout=30)
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
            return subprocess.CompletedProcess(args, proc.returncode, out, err)

        res = run(["topic", "echo", "/latched_text", "--once", "--timeout", "30"])
        assert res.returncode == 0, res.stderr
        assert yaml.safe_load(res.stdout.split("---")[0]) == {
            "data": "published before anyone listened"}

        res = run(["topic", "echo", "/latched_text", "--once", "--timeout", "3",
                   "--qos-durability", "volatile"])
        one_line_error(res, 3, "no message on /latched_text within 3 s")
        assert res.stdout == ""

        res = run(["topic", "echo", "/best_effort_text", "--once", "--timeout", "30",
                   "--json"])
        assert res.returncode == 0, res.stderr
        assert json.loads(res.stdout)["data"].startswith("tick ")
    finally:
        probe.close()
    t = time.monotonic()
    res = cli(["topic", "echo", "/not_there", "--timeout", "2"], domain_id)
    one_line_error(res, 2, "/not_there", "does not exist")
    assert res.stdout == "" and time.monotonic() - t < 30


@pytest.mark.parametrize("args,keywords", [
    (["topic", "echo", "/a", "--timeout", "-1"], ["--timeout must be"]),
    (["topic", "echo", "bad name!"], ["invalid topic name"]),
    (["topic", "echo", "/a", "no_such_pkg/msg/Nope", "--timeout", "1"], ["not installed"]),
    (["topic", "echo", "/a", "--qos-reliability", "sometimes"], ["invalid choice"]),
    (["topic", "echo", "/a", "std_msgs/msg/String", "--qos-profile", "nonsense",
      "--timeout", "1"], ["--qos-profile must be one of"]),
    (["topic", "echo", "/a", "std_msgs/msg/String", "--field", "data.nope", "--timeout",
      "1"], ["invalid field 'data.nope'"]),
    (["topic"], ["required"]),
    (["param", "get", "simulator"], ["required"]),
], ids=lambda v: " ".join(v) if isinstance(v, list) and v and v[0] in ("topic", "param")
    else None)
def test_usage_errors_are_one_line(args, keywords):
    one_line_error(cli(args), 2, *keywords)


def test_message_to_dict_walks_the_fields_like_rosidl_runtime_py():
    from nav_msgs.msg import Odometry
    m = Odometry(child_frame_id="base_link")
    m.pose.covariance = [float(i) for i in range(36)]
    m.pose.pose.position.x = float("nan")
    d = message_to_dict(m)
    assert list(d) == ["header", "child_frame_id", "pose", "twist"]
    assert d["pose"]["covariance"] == list(range(36))
    cut = message_to_dict(m, truncate_length=4)
    assert cut["pose"]["covariance"] == [0.0, 1.0, 2.0, 3.0, "..."]
    assert message_to_dict(m, no_arr=True)["pose"]["covariance"] == "<array type: double[36]>"
    assert message_to_dict(m, json_safe=True)["pose"]["pose"]["position"]["x"] == "nan"


# ======================================================================= bag info
def mcap_library_counts(path: Path) -> tuple[dict[str, int], dict[str, int], int, int]:
    """Per-topic counts from the mcap library's summary statistics and from reading every
    message, with the statistics' start and end times (independent of BagReader)."""
    from mcap.reader import make_reader
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        stats = {summary.channels[c].topic: n
                 for c, n in summary.statistics.channel_message_counts.items()}
        read: dict[str, int] = {}
        for _, channel, _ in reader.iter_messages():
            read[channel.topic] = read.get(channel.topic, 0) + 1
    return stats, read, summary.statistics.message_start_time, \
        summary.statistics.message_end_time


def utc_text(ns: int) -> str:
    sec, frac = divmod(ns, 1_000_000_000)
    t = datetime.fromtimestamp(sec, timezone.utc)
    return f"{t.strftime('%b')} {t.day:2d} {t.strftime('%Y %H:%M:%S')}.{frac:09d} " \
           f"({sec}.{frac:09d})"


@pytest.mark.parametrize("bag", ["car_demo.mcap", "hovercraft_demo.mcap"])
def test_bag_info_of_a_shipped_bag_matches_the_reader_and_the_mcap_library(bag):
    path = ROOT / "bags" / bag
    stats, read, start, end = mcap_library_counts(path)
    ours = {t.topic: t.message_count for t in BagReader(path).topics.values()}
    assert stats == read == ours
    res = cli(["bag", "info", f"bags/{bag}", "--json"])
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    assert {t["name"]: t["count"] for t in info["topics"]} == stats
    assert info["messages"] == sum(stats.values())
    assert (info["start_ns"], info["end_ns"], info["duration_ns"]) == (start, end, end - start)
    assert info["bag_size"] == path.stat().st_size and info["storage_id"] == "mcap"
    assert all(t["serialization_format"] == "cdr" for t in info["topics"])

    res = cli(["bag", "info", f"bags/{bag}"], env={"TZ": "UTC"})
    assert res.returncode == 0 and res.stderr == "", res.stderr
    text = res.stdout
    print(text)
    head = [ln for ln in text.splitlines() if ln and not ln.startswith(" ")]
    assert [ln.split(":")[0] for ln in head] == [
        "Files", "Bag size", "Storage id", "ROS Distro", "Duration", "Start", "End", "Messages",
        "Topic information", "Service", "Service information"]
    assert f"Files:             bags/{bag}\n" in text
    assert f"Messages:          {sum(stats.values())}\n" in text
    assert f"Start:             {utc_text(start)}\n" in text
    assert f"End:               {utc_text(end)}\n" in text
    dur = end - start
    assert f"Duration:          {dur // 10**9}.{dur % 10**9:09d}s\n" in text
    rows = re.findall(r"Topic: (\S+) \| Type: (\S+) \| Count: (\d+) \| "
                      r"Serialization Format: (\w+)", text)
    assert {r[0]: int(r[2]) for r in rows} == stats
    assert {r[0]: r[1] for r in rows} == {t.topic: t.msgtype
                                           for t in BagReader(path).topics.values()}
    res = cli(["bag", "info", f"bags/{bag}", "-t"])
    assert res.stdout.split() == [t["name"] for t in info["topics"]]


def test_bag_info_of_rosbag2_directories_single_and_split(tmp_path):
    """A bag written by rosbags' rosbag2 writer (metadata.yaml + .mcap), and a split bag
    (two .mcap files listed in metadata.yaml): counts summed, start of the first, end of
    the last, size of the whole directory as rosbag2 counts it."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    one = tmp_path / "rosbag2_bag"
    with Writer(one, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
        d = w.add_connection("/other", "std_msgs/msg/String", typestore=ts)
        for i in range(7):
            w.write(c if i % 3 else d, T0 + i * 100_000_000,
                    serialize_message(String(data=str(i))))
    res = cli(["bag", "info", str(one), "--json"])
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    assert info["files"] == ["rosbag2_bag.mcap"]
    assert {t["name"]: t["count"] for t in info["topics"]} == {"/chatter": 4, "/other": 3}
    assert (info["start_ns"], info["end_ns"]) == (T0, T0 + 600_000_000)
    assert info["bag_size"] == sum(f.stat().st_size for f in one.iterdir())
    assert info["ros_distro"] == yaml.safe_load((one / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"]["ros_distro"]

    split = tmp_path / "split_bag"
    split.mkdir()
    names = ["split_bag_0.mcap", "split_bag_1.mcap"]
    for k, name in enumerate(names):
        with BagWriter(split / name) as w:
            w.add_topic("/chatter", "std_msgs/msg/String", qos=[qosmod.profile()])
            for i in range(5 + k):
                w.write("/chatter", serialize_message(String(data=f"{k}.{i}")),
                        T0 + (10 * k + i) * 10**9)
    (split / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": {
        "version": 9, "storage_identifier": "mcap", "relative_file_paths": names,
        "ros_distro": "jazzy"}}))
    res = cli(["bag", "info", str(split)], env={"TZ": "UTC"})
    assert res.returncode == 0, res.stderr
    assert "Files:             split_bag_0.mcap\n" + " " * 19 + "split_bag_1.mcap\n" in res.stdout
    assert "Messages:          11\n" in res.stdout and "Count: 11 |" in res.stdout
    assert f"End:               {utc_text(T0 + 15 * 10**9)}\n" in res.stdout


@pytest.mark.parametrize("case", ["cut short", "not MCAP", "empty", "absent", "no mcap in dir",
                                  "sqlite3 bag", "listed file missing"])
def test_bag_info_refuses_damaged_and_non_bag_files_with_one_line(tmp_path, case):
    src = ROOT / "bags" / "car_demo.mcap"
    target = tmp_path / "bag.mcap"
    keyword = {"cut short": "cut short or damaged", "not MCAP": "not an MCAP file",
               "empty": "not an MCAP file", "absent": "does not exist",
               "no mcap in dir": "neither an MCAP file nor a bag directory",
               "sqlite3 bag": "not supported", "listed file missing": "not there"}[case]
    if case == "cut short":
        target.write_bytes(src.read_bytes()[:src.stat().st_size // 2])
    elif case == "not MCAP":
        shutil.copy(ROOT / "README.md", target)
    elif case == "empty":
        target.write_bytes(b"")
    elif case == "no mcap in dir":
        target = tmp_path / "dir"
        target.mkdir()
        (target / "notes.txt").write_text("x")
    elif case in ("sqlite3 bag", "listed file missing"):
        target = tmp_path / "dir"
        target.mkdir()
        meta = {"storage_identifier": "sqlite3" if case == "sqlite3 bag" else "mcap",
                "relative_file_paths": ["dir_0.db3" if case == "sqlite3 bag" else "gone.mcap"]}
        (target / "metadata.yaml").write_text(yaml.safe_dump(
            {"rosbag2_bagfile_information": meta}))
    res = cli(["bag", "info", str(target)])
    one_line_error(res, 2, keyword)
    assert res.stdout == ""


# ======================================================================= param
def _sim_get(probe: Probe, name: str):
    """The value of a simulator parameter read by the test's own GetParameters client."""
    client = probe.node.create_client(GetParameters, "/simulator/get_parameters")
    try:
        res = probe.call(client, GetParameters.Request(names=[name]), 30)
    finally:
        probe.node.destroy_client(client)
    return res.values[0]


def test_param_list_describe_get_set_on_a_running_simulator(sim):
    probe, d = sim.probe, sim.domain
    res = cli(["param", "list", "simulator", "--json", "--param-type"], d)
    assert res.returncode == 0, res.stderr
    params = {p["name"]: p["type"] for p in json.loads(res.stdout)["parameters"]}
    assert {"system", "seed", "use_sim_time"} <= set(params)
    text = cli(["param", "list", "/simulator"], d).stdout
    assert text.splitlines() == [f"  {n}" for n in sorted(params)]

    res = cli(["param", "describe", "simulator", *sorted(params), "--json"], d)
    assert res.returncode == 0, res.stderr
    descs = {p["name"]: p for p in json.loads(res.stdout)["parameters"]}
    # an in-range double that may change at run time (rate, if it is still there), and a
    # read-only one
    ranged = [n for n, p in descs.items() if p["type"] == "double" and not p["read_only"]
              and "min" in p and p["max"] < 1e9 and p["min"] < p["max"]]
    name = "rate" if "rate" in ranged else sorted(ranged)[0]
    lo, hi = descs[name]["min"], descs[name]["max"]
    read_only = "seed" if descs.get("seed", {}).get("read_only") else \
        sorted(n for n, p in descs.items() if p["read_only"])[0]
    text = cli(["param", "describe", "simulator", name, read_only], d).stdout
    assert f"Parameter name: {name}\n  Type: double\n" in text
    assert f"    Min value: {lo}\n    Max value: {hi}\n" in text
    assert f"Parameter name: {read_only}\n" in text and "    Read only: true" in text

    before = _sim_get(probe, name).double_value
    res = cli(["param", "get", "simulator", name], d)
    assert res.stdout == f"Double value is: {before}\n", res.stdout
    # an in-range value given as an integer (YAML int -> the parameter's double)
    new = next((v for v in (2, 3, 4) if lo < v < hi and v != before), (lo + hi) / 2)
    res = cli(["param", "set", "simulator", name, str(new)], d)
    assert res.returncode == 0 and res.stdout == "Set parameter successful\n", res.stderr
    assert _sim_get(probe, name).double_value == float(new)
    assert cli(["param", "get", "simulator", name, "--hide-type"], d).stdout == \
        f"{float(new)}\n"
    got = json.loads(cli(["param", "get", "simulator", name, "--json"], d).stdout)
    assert got == {"node": "/simulator", "name": name, "type": "double", "value": float(new)}

    # refused by the node: its reason, exit 3, value unchanged
    res = cli(["param", "set", "simulator", name, str(hi * 10 + 1)], d)
    line = one_line_error(res, 3, "Setting parameter failed", "out of range", f"{hi}")
    print(f"param set {name} {hi * 10 + 1}: {line}")
    res = cli(["param", "set", "simulator", read_only, "5"], d)
    print(f"param set {read_only} 5: " + one_line_error(res, 3, "read-only", read_only))
    assert _sim_get(probe, name).double_value == float(new)
    # bad input here: exit 2, one line
    one_line_error(cli(["param", "set", "simulator", name, "abc"], d), 2, "is not a double")
    one_line_error(cli(["param", "get", "simulator", "no_such_parameter"], d), 2,
                   "no parameter no_such_parameter")
    one_line_error(cli(["param", "describe", "simulator", "no_such_parameter"], d), 2,
                   "no parameter no_such_parameter")
    assert cli(["param", "set", "simulator", name, repr(before)], d).returncode == 0
    assert _sim_get(probe, name).double_value == before


def test_param_on_an_absent_node_is_one_line(domain_id):
    for verb in (["get", "nobody", "rate"], ["set", "nobody", "rate", "1"],
                 ["list", "nobody"], ["describe", "nobody", "rate"]):
        res = cli(["param", *verb, "--timeout", "2"], domain_id)
        one_line_error(res, 2, "node /nobody not found")
        assert res.stdout == ""


# ======================================================================= replay --clock
def clock_bag(tmp_path: Path) -> tuple[Path, list[int]]:
    """/chatter at irregular times over 3 s and a recorded /clock with bogus stamps (it
    must not be replayed under --clock)."""
    spacing_ms = [40, 130, 70, 210, 90, 160, 50, 120]
    times, t = [], T0
    for i in range(24):
        t += spacing_ms[i % len(spacing_ms)] * 1_000_000
        times.append(t)
    path = tmp_path / "clock.mcap"
    with BagWriter(path) as w:
        w.add_topic("/chatter", "std_msgs/msg/String", qos=[qosmod.profile()])
        w.add_topic("/clock", "rosgraph_msgs/msg/Clock",
                    qos=[qosmod.profile(reliability="best_effort")])
        for i, ti in enumerate(times):
            w.write("/chatter", serialize_message(String(data=str(i))), ti)
            c = Clock()
            c.clock.sec = 42
            w.write("/clock", serialize_message(c), ti)
    return path, times


def test_replay_clock_follows_the_bags_time_at_rate_2(tmp_path, domain_id):
    bag, times = clock_bag(tmp_path)
    overrides = tmp_path / "qos.yaml"
    overrides.write_text("/chatter: {durability: transient_local, depth: 50}\n")
    rate, hz = 2.0, 50.0
    probe = Probe(domain_id, "ros_tools_clock")
    clocks: list[tuple[float, int]] = []
    chatter: list[tuple[float, int]] = []
    probe.node.create_subscription(
        Clock, "/clock", lambda m: clocks.append(
            (time.monotonic(), m.clock.sec * 10**9 + m.clock.nanosec)),
        QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    probe.node.create_subscription(
        String, "/replayed/chatter", lambda m: chatter.append((time.monotonic(), int(m.data))),
        QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    cmd = CLI + ["replay", str(bag), "-r", str(rate), "--clock", str(hz),
                 "--remap", "/chatter:=/replayed/chatter", "--qos-profile-overrides-path",
                 str(overrides), "--wait-for-subscribers", "30", "--delay", "0.4", "--json"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=ros_env(domain_id), cwd=ROOT)
    durability = []
    try:
        assert probe.spin_until(lambda: len(chatter) >= len(times) or proc.poll() is not None,
                                90), proc.stderr.read() if proc.poll() is not None else ""
        durability = [p.qos_profile.durability for p in
                      probe.node.get_publishers_info_by_topic("/replayed/chatter")]
        probe.spin_until(lambda: proc.poll() is not None, 30)
        probe.spin_for(0.5)            # what the player sent before it exited, still queued
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        probe.close()
    assert proc.returncode == 0, err
    stats = json.loads(out.strip().splitlines()[-1])
    assert stats["per_topic"] == {"/chatter": len(times)}         # the bag's /clock is not
    assert stats["remapped"] == {"/chatter": "/replayed/chatter"}
    assert durability == [DurabilityPolicy.TRANSIENT_LOCAL]      # the override file
    assert [i for _, i in chatter] == list(range(len(times)))
    stamps = np.array([c for _, c in clocks])
    wall = np.array([w for w, _ in clocks])
    # waiting: the window's start; after the end: the last message's time; never the bag's
    # own /clock (sec 42)
    assert stamps.min() == times[0] == stats["clock_first_ns"]
    assert stamps.max() == times[-1] == stats["clock_last_ns"] and stamps[-1] == times[-1]
    assert np.all(np.diff(stamps) >= 0)                          # one pass: never backwards
    running = (stamps > times[0]) & (stamps < times[-1])
    assert running.sum() >= 0.5 * (times[-1] - times[0]) * 1e-9 / rate * hz
    slope, icpt = np.polyfit(wall[running] - wall[0], stamps[running] * 1e-9, 1)
    assert abs(slope / rate - 1) < 0.03, slope
    # each message arrives when the clock reads (about) its log time
    at_arrival = icpt + slope * (np.array([w for w, _ in chatter]) - wall[0])
    lag = at_arrival - np.asarray(times) * 1e-9
    print(f"/clock at {hz:g} Hz, rate {rate:g}: {len(stamps)} stamps, slope {slope:.4f} bag "
          f"s per wall s, message lag on the clock median {np.median(lag) * 1e3:.1f} ms, "
          f"max {np.abs(lag).max() * 1e3:.1f} ms (bag time)")
    assert abs(np.median(lag)) < 0.05 and np.abs(lag).max() < 0.2


@pytest.mark.parametrize("args,keywords", [
    (["--remap", "/a/b"], ["--remap", "OLD:=NEW"]),
    (["--clock", "0"], ["--clock must be in"]),
    (["--read-ahead-queue-size", "0"], ["--read-ahead-queue-size must be in"]),
    (["--start-offset", "nan"], ["--start-offset must be a finite number"]),
    (["--start", "-1"], ["--start must be >= 0"]),
    (["--playback-duration", "0"], ["--playback-duration must be > 0"]),
    (["--regex", "("], ["--regex", "not a regular expression"]),
    (["--qos-profile-overrides-path", "QOS"], ["unexpected key 'colour'"]),
    (["--qos-profile-overrides-path", "nope.yaml"], ["does not exist"]),
], ids=lambda v: " ".join(v) if isinstance(v, list) and v and v[0].startswith("-") else None)
def test_replay_flag_errors_are_one_line(tmp_path, args, keywords):
    qos = tmp_path / "qos.yaml"
    qos.write_text("/odom: {colour: red}\n")
    args = [str(qos) if a == "QOS" else a for a in args]
    res = cli(["replay", "bags/car_demo.mcap", "--delay", "0", *args])
    one_line_error(res, 2, *keywords)
    assert res.stdout == ""


def test_param_value_is_converted_into_the_declared_type():
    from rcl_interfaces.msg import ParameterDescriptor as D
    from density_planner_ros.cli.ros2.param import ToolError, parameter_value, python_value

    def conv(text, t, **kw):
        return python_value(parameter_value(text, D(name="p", type=t, **kw)))
    assert conv("2", 3) == 2.0 and isinstance(conv("2", 3), float)
    assert conv("1e-3", 3) == 0.001                   # YAML 1.1 reads it as a string
    assert conv("0.005", 4) == "0.005" and conv("'x y'", 4) == "x y" and conv("a: b: c", 4)
    assert conv("2.0", 2) == 2 and conv("[1, 2.5]", 8) == [1.0, 2.5] and conv("[]", 9) == []
    assert conv("true", 1) is True and conv("[1, 2]", 7) == [1, 2]
    assert conv("3", 4, dynamic_typing=True) == 3      # dynamic typing: YAML's own guess
    for text, t in (("abc", 3), ("2.5", 2), ("1", 1), ("[1, x]", 8), ("3", 6)):
        with pytest.raises(ToolError, match="is not"):
            conv(text, t)
