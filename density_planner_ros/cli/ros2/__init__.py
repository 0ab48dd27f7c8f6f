"""Stand-ins for the ``ros2`` tools that PyPI lacks (no ros2cli, no rosbag2 there).

``density-planner topic``, ``node``, ``service``, ``lifecycle``, ``param`` and ``bag info``
(cli/bag_info.py) behave and print like their ``ros2`` namesakes of ROS 2 Jazzy (ros2cli
0.32, rosbag2 0.26), built from what is on PyPI:

* ``topic echo TOPIC [TYPE]`` (:mod:`.topic`) finds the topic's type on the graph
  (``get_topic_names_and_types``), subscribes with a QoS every publisher is compatible with
  (ros2cli's rule: the ``--qos-profile`` preset, default ``sensor_data``, made reliable
  when every publisher is reliable and transient local when every one is; explicit
  ``--qos-*`` flags win) and prints each message as YAML followed by ``---``
  (:mod:`.messages`) or, with ``--json``, one JSON object per line (non-finite floats as
  the strings ``"nan"``, ``"inf"``, ``"-inf"``; bytes as lists of integers).
* ``param`` (:mod:`.param`) talks to the node's standard parameter services
  (``/NODE/get_parameters``, ``set_parameters``, ``list_parameters``,
  ``describe_parameters``; rcl_interfaces).
* ``topic list|info|hz`` (:mod:`.topic`), ``node list`` (:mod:`.node`), ``service call``
  (:mod:`.service`) and ``lifecycle nodes|get|set`` (:mod:`.lifecycle`) print what their
  ros2cli namesakes print. The ``list`` verbs spin for discovery until the graph has
  settled (at most ``--spin-time``); the others wait for the thing they name.

Exit status: 0 done; 2 bad input or nothing to talk to (a topic or node absent within
``--timeout``, an unknown parameter, a damaged or non-bag file, a VALUE that is not of the
parameter's type), one line on stderr; 3 the node refused a ``param set`` (its reason on
stderr) or ``topic echo --once`` got no message within ``--timeout``. Ctrl-C ends
``topic echo`` with 0. rclpy is imported only when a command runs.

Every call goes through the graph daemon (cli/ros2/graph_daemon.py: one long-lived
participant per environment, started by the first call, ``density-planner daemon
stop|status``), so it needs neither discovery nor ``import rclpy`` of its own: it answers in
a fraction of a second once the daemon runs; ``--no-daemon`` runs it in its own process.
"""
from __future__ import annotations

from typing import Any

from density_planner_ros.cli.ros2 import daemon, lifecycle, node, param, service, topic


def add_parsers(sub: Any) -> None:
    """The ``ros2`` verbs as subcommands, with ros2cli's flag names (and ``--no-daemon``),
    and ``daemon`` for the graph daemon that serves them."""
    for verb in (topic, node, service, lifecycle, param):
        verb.add_parser(sub)
        daemon.add_no_daemon(sub.choices[verb.__name__.rsplit(".", 1)[-1]])
    daemon.add_parser(sub)
