"""``ros2 bag play``'s flags for ``mcap_replay``, ``density-planner replay`` and
``density-planner bag play``, in a module of their own: the command line builds its parser
without importing the player (the MCAP reader, numpy)."""
from __future__ import annotations

import argparse

#: ``--clock`` without a value (rosbag2's default) [Hz].
DEFAULT_CLOCK_HZ = 40.0


class Flag(argparse.Action):
    """Store a value and remember the flag it was given with (aliases: messages name the
    spelling the user typed)."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values)
        flags = dict(getattr(namespace, "flags_given", None) or {})
        flags[self.dest] = option_string
        namespace.flags_given = flags


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``ros2 bag play``'s flags (rosbag2, Jazzy) where they mean something here, and the
    earlier names as aliases (``--start``, ``--duration``)."""
    p.add_argument("file", metavar="bag_path", help=".mcap file or rosbag2 bag directory")
    p.add_argument("-r", "--rate", type=float, default=1.0, action=Flag,
                   help="playback speed factor (default 1)")
    p.add_argument("--topics", nargs="+", default=None, metavar="topic",
                   help="only these topics (with --regex: these and the matching ones; "
                        "default: all)")
    p.add_argument("-e", "--regex", default="", help="only topics matching this regular "
                   "expression (full match)")
    p.add_argument("--exclude-topics", nargs="+", default=None, metavar="topic",
                   help="not these topics (default: none)")
    p.add_argument("-x", "--exclude-regex", default="", help="not the topics matching this "
                   "regular expression (full match)")
    p.add_argument("-l", "--loop", action="store_true", help="repeat until Ctrl-C")
    p.add_argument("--start-offset", "--start", dest="start", type=float, default=0.0,
                   action=Flag, metavar="S", help="start this many seconds into the bag")
    p.add_argument("--playback-duration", "--duration", dest="duration", type=float,
                   default=None, action=Flag, metavar="D",
                   help="play this many bag seconds (negative: the whole bag, the default)")
    p.add_argument("-d", "--delay", type=float, default=0.5, action=Flag,
                   help="sleep this long before each pass [s] (publisher discovery; default "
                        "0.5)")
    p.add_argument("-m", "--remap", nargs="+", default=[], metavar="OLD:=NEW",
                   help="rename topics, e.g. /odom:=/replayed/odom")
    p.add_argument("--namespace", default=None, metavar="NS",
                   help="publish the bag's robot (its topics under the namespace of its "
                        ".../scenario topic) under NS instead, e.g. a /r1 bag as /r2/...; "
                        "'/' = the root; global topics stay (default: the recorded namespace)")
    p.add_argument("--read-ahead-queue-size", type=int, default=1000, action=Flag,
                   metavar="N", help="messages read from the file ahead of publishing "
                   "(default 1000)")
    p.add_argument("--qos-profile-overrides-path", default=None, metavar="FILE",
                   help="YAML {topic: {reliability: ..., durability: ..., depth: ...}} "
                        "replacing the recorded QoS of those topics (default: none)")
    clock = p.add_mutually_exclusive_group()
    clock.add_argument("--clock", type=float, nargs="?", const=DEFAULT_CLOCK_HZ, default=None,
                       action=Flag, metavar="HZ",
                       help=f"publish /clock from the bag's time at HZ (default "
                            f"{DEFAULT_CLOCK_HZ:g}); the bag's own /clock is not replayed")
    clock.add_argument("--clock-topics", nargs="+", default=None, metavar="topic",
                       help="publish /clock just before each message of these topics "
                            "(default: none)")
    clock.add_argument("--clock-topics-all", action="store_true",
                       help="publish /clock just before every message")
    p.add_argument("--linger", type=float, default=0.0, action=Flag,
                   help="keep publishing latched topics this long after the end [s]; "
                        "negative: until Ctrl-C")
    p.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="TIMEOUT",
                   action=Flag, help="before starting, wait up to TIMEOUT s until every "
                   "replayed topic has a subscriber")
    p.add_argument("--no-latched-state", action="store_true", help="with --start-offset: do "
                   "not publish the last latched messages before the start")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--json", action="store_true", help="print the statistics as JSON")
