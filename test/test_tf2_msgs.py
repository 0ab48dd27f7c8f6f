"""vendor/tf2_msgs: the TFMessage built for the wheels is the real ROS 2 Jazzy type.

The PyPI wheels have no tf2_msgs, so tools/build_msgs.sh builds one (TFMessage only).
RViz, Foxglove, tf2 and rosbags decode /tf by type name and hash, so ours must have the
real type's name, definition and RIHS01 hash: checked here against rosbags' own
typestore of Jazzy (written independently of rosidl), and over DDS between two processes
(the hash the publisher announces in the graph, and a message that arrives intact).
"""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")
tf2_msg = pytest.importorskip("tf2_msgs.msg")
typesys = pytest.importorskip("rosbags.typesys")

from density_planner_ros.bag.schema import message_definition, msg_file  # noqa: E402
from density_planner_ros.graph.processes import ros_env  # noqa: E402
from ros_probe import Probe  # noqa: E402  (test/ros_probe.py)

ROOT = Path(__file__).resolve().parents[1]
TYPE = "tf2_msgs/msg/TFMessage"


def _jazzy():
    return typesys.get_typestore(typesys.Stores.ROS2_JAZZY)


def test_the_built_type_hash_is_the_real_one():
    """rosidl's RIHS01 of our build (share/tf2_msgs/msg/TFMessage.json) equals the hash
    rosbags computes for Jazzy's tf2_msgs/msg/TFMessage."""
    desc = json.loads(msg_file(TYPE).with_suffix(".json").read_text())
    ours = {h["type_name"]: h["hash_string"] for h in desc["type_hashes"]}[TYPE]
    assert ours == _jazzy().hash_rihs01(TYPE)
    assert ours.startswith("RIHS01_")


def test_the_definition_is_the_real_one():
    """The full ros2msg text a bag stores for /tf (ours, from the installed .msg files),
    parsed by rosbags, gives field for field the types of rosbags' Jazzy typestore, and
    the source file is the upstream one line."""
    assert (ROOT / "vendor/tf2_msgs/msg/TFMessage.msg").read_text() == \
        "geometry_msgs/TransformStamped[] transforms\n"
    ours = typesys.get_types_from_msg(message_definition(TYPE), TYPE)
    assert {TYPE, "geometry_msgs/msg/TransformStamped", "std_msgs/msg/Header"} <= set(ours)
    jazzy = _jazzy()
    assert {name: jazzy.fielddefs[name] for name in ours} == ours


_PUBLISHER = textwrap.dedent("""
    import sys, time
    import rclpy
    from geometry_msgs.msg import TransformStamped
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from tf2_msgs.msg import TFMessage
    rclpy.init()
    node = rclpy.create_node("tf_publisher")
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pub = node.create_publisher(TFMessage, "tf_static", qos)
    msg = TFMessage()
    for parent, child, x in (("map", "odom", 1.5), ("odom", "base_link", -0.25)):
        t = TransformStamped()
        t.header.frame_id, t.child_frame_id = parent, child
        t.header.stamp.sec, t.header.stamp.nanosec = 12, 345
        t.transform.translation.x = x
        t.transform.rotation.z, t.transform.rotation.w = 0.6, 0.8
        msg.transforms.append(t)
    pub.publish(msg)
    print("published", flush=True)
    end = time.monotonic() + float(sys.argv[1])
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
    node.destroy_node()
    rclpy.shutdown()
""")


def test_round_trip_between_two_processes(domain_id):
    """A TFMessage published (latched) by another process arrives field for field, and the
    graph announces the real type hash for it."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    pub = subprocess.Popen([sys.executable, "-c", _PUBLISHER, "30"], env=ros_env(domain_id),
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    probe = Probe(domain_id, "tf_subscriber")
    got: list = []
    try:
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        probe.node.create_subscription(tf2_msg.TFMessage, "/tf_static", got.append, qos)
        assert probe.spin_until(lambda: bool(got), 30), "no TFMessage arrived"
        infos = probe.node.get_publishers_info_by_topic("/tf_static")
    finally:
        probe.close()
        pub.kill()
        out = pub.communicate(timeout=10)[0]
    assert "published" in out, out
    msg = got[0]
    assert [(t.header.frame_id, t.child_frame_id) for t in msg.transforms] == [
        ("map", "odom"), ("odom", "base_link")]
    assert [t.transform.translation.x for t in msg.transforms] == [1.5, -0.25]
    assert all((t.header.stamp.sec, t.header.stamp.nanosec) == (12, 345)
               and (t.transform.rotation.z, t.transform.rotation.w) == (0.6, 0.8)
               for t in msg.transforms)
    assert [i.topic_type for i in infos] == [TYPE]
    assert str(infos[0].topic_type_hash) == _jazzy().hash_rihs01(TYPE)
