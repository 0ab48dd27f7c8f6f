"""mcap_recorder: record topics into one ``.mcap`` file in rosbag2's layout.

``mcap_recorder [-o FILE] [--all] [TOPIC ...]`` (or ``--ros-args -p output:=... -p
topics:=[...]``). Without topics it records this package's graph (:data:`DEFAULT_TOPICS`);
``--all`` records every topic it discovers. Topics are subscribed as they appear (the
graph is polled every ``discovery_period`` s), with the type the graph reports and a QoS
that matches every publisher's offer (reliable / transient local only when all offers
are, as rosbag2 does): latched messages published before the recorder started are
recorded too. The package's own topics (:data:`KNOWN_TOPICS`, types known) are subscribed
at start-up already, before their publishers exist, so that a volatile topic's first
message is not lost to discovery latency; their QoS is re-adapted if an offer turns out
incompatible. A channel is written with its first message, carrying the offers seen then.
Each subscription holds up to ``queue_depth`` messages (keep last, 1000 by default) until
the recorder takes them: a recorder starved of CPU for a while (2 loaded cores) keeps every
message of a 200 Hz /clock for 5 s instead of dropping the oldest after half a second.

Each message is written as the raw CDR bytes the subscription delivers (``raw=True``, no
decode), ``log_time`` = receive time and ``publish_time`` = source time of the message
info. Schemas carry the full ``.msg`` text with every dependency, channels the offers as
``offered_qos_profiles`` (:mod:`density_planner_ros.bag`). Chunks (zstd by default) are
closed at ``chunk_size`` bytes or ``flush_interval`` s and handed to the OS at once, so a
SIGKILL loses at most the last ``flush_interval`` seconds; SIGINT/SIGTERM close the file
cleanly (summary, indexes, statistics).
"""
from __future__ import annotations

import argparse
import importlib
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from rclpy.context import Context
from rclpy.node import Node

from density_planner_ros.bag import qos as qosmod
from density_planner_ros.bag.schema import SchemaNotFound, message_definition
from density_planner_ros.bag.writer import BagWriter
from density_planner_ros.core.model.settings import setting, validate_settings
from density_planner_ros.graph import interfaces as ifc
from density_planner_ros.nodes.common import declare_settings, run_node
from rclpy.utilities import remove_ros_args

#: Every topic of this package's graph (graph/interfaces.py: relative names, resolved in
#: the recorder's namespace) and its type: these are subscribed at start-up, before their
#: publishers appear, so that even the first message of a volatile topic (the one
#: risk_report of a plan) is recorded.
KNOWN_TOPICS = {i.name: i.type for i in ifc.TOPICS}
#: The latched ones (transient local publishers).
KNOWN_LATCHED = frozenset(i.name for i in ifc.TOPICS if i.latched)
DEFAULT_TOPICS = tuple(KNOWN_TOPICS)
COMPRESSIONS = ("zstd", "lz4", "none")


@dataclass(frozen=True)
class RecorderParameters:
    """Every parameter of the recorder (all read-only: they shape the file). The command
    line's options set the defaults the parameters are declared with."""

    output: str = setting("", "The .mcap file to write (must not exist)", read_only=True)
    topics: tuple = setting(DEFAULT_TOPICS, "Topics to record (relative names resolve in "
                            "the recorder's namespace); default: the package's graph",
                            read_only=True, items=str)
    all_topics: bool = setting(False, "Record every discovered topic (topics is ignored)",
                               read_only=True, param="all")
    compression: str = setting("zstd", "Chunk compression", choices=COMPRESSIONS,
                               read_only=True)
    chunk_size: int = setting(1 << 20, "Uncompressed chunk size [bytes]",
                              range=(1024, 1 << 30), read_only=True)
    flush_interval: float = setting(1.0, "Close and write the open chunk at least this "
                                    "often [s]", range=(0.01, 3600.0), read_only=True)
    discovery_period: float = setting(0.2, "Poll the graph for new topics this often [s]",
                                      range=(0.01, 60.0), read_only=True)
    queue_depth: int = setting(1000, "Messages each subscription holds until the recorder "
                               "takes them; a topic loses its oldest when the recorder "
                               "stalls longer than this many messages (the default: 5 s of "
                               "a 200 Hz /clock)", range=(1, 100000), read_only=True)

    def __post_init__(self) -> None:
        validate_settings(self)


#: the node's parameters (no file in config/nodes: the command line sets them)
PARAMETERS = RecorderParameters


def message_class(type_name: str) -> Any:
    """The installed Python class of ``pkg/msg/Type`` (rclpy needs it to subscribe)."""
    pkg, ns, typ = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{ns}"), typ)


def known_topics(node: Node) -> dict[str, tuple[str, bool]]:
    """The package's topics resolved in ``node``'s namespace: name -> (type, latched)."""
    return {node.resolve_topic_name(name): (typ, name in KNOWN_LATCHED)
            for name, typ in KNOWN_TOPICS.items()}


def default_output() -> str:
    return time.strftime("recording_%Y%m%d_%H%M%S.mcap")


class _Topic:
    """One recorded topic: its subscription, requested QoS and (once known) channel."""

    def __init__(self, name: str, type_name: str, cls: Any, definition: str):
        self.name, self.type_name, self.cls, self.definition = name, type_name, cls, definition
        self.sub: Any = None
        self.request: dict[str, Any] = {}
        self.channel: int | None = None
        self.adapted = False          # QoS checked against the publishers' offers


class McapRecorder(Node):
    def __init__(self, output: str = "", topics: Sequence[str] = (), all_topics: bool = False,
                 *, context: Context | None = None, **options: Any) -> None:
        """``output`` (empty: ``recording_<date>_<time>.mcap``), ``topics`` (empty: the
        package's graph), ``all_topics`` and ``options`` (other fields of
        :class:`RecorderParameters`) are the defaults of the parameters."""
        super().__init__("mcap_recorder", context=context)
        p = declare_settings(self, RecorderParameters(
            output=output or default_output(), topics=tuple(topics) or DEFAULT_TOPICS,
            all_topics=bool(all_topics), **options))
        self.output, self.all_topics, self.compression = p.output, p.all_topics, p.compression
        self.topics = [self.resolve_topic_name(t) for t in p.topics]
        self.chunk_size, self.flush_interval = p.chunk_size, p.flush_interval
        period, self.depth = p.discovery_period, p.queue_depth
        self.writer = BagWriter(self.output, compression=self.compression,
                                chunk_size=self.chunk_size, flush_interval=self.flush_interval)
        self.state: dict[str, _Topic] = {}
        self.skipped: set[str] = set()
        known = known_topics(self)
        for name in (known if self.all_topics else self.topics):
            if name in known:      # known type: subscribe before any publisher exists
                type_name, latched = known[name]
                self._subscribe(name, type_name, qosmod.profile(
                    "keep_last", self.depth, "reliable",
                    "transient_local" if latched else "volatile"),
                    note="before its publisher")
        self._discover()
        self.create_timer(period, self._discover)
        self.create_timer(min(self.flush_interval, 0.25), self.writer.maybe_flush)
        what = "every topic" if self.all_topics else f"{len(self.topics)} topics"
        self.get_logger().info(f"recording {what} to {self.output} ({self.compression}, "
                               f"chunks of {self.chunk_size} B or {self.flush_interval:g} s)")

    # ------------------------------------------------------------------ subscriptions
    def _subscribe(self, name: str, type_name: str, request: dict[str, Any],
                   note: str = "") -> _Topic | None:
        st = self.state.get(name)
        if st is None or st.type_name != type_name:
            try:
                cls = message_class(type_name)
                definition = message_definition(type_name)
            except (ImportError, AttributeError, ValueError, SchemaNotFound) as exc:
                self.skipped.add(name)
                self.get_logger().warning(f"not recording {name} ({type_name}): {exc}")
                return None
            if st is not None and st.sub is not None:
                self.destroy_subscription(st.sub)
            st = _Topic(name, type_name, cls, definition)
            self.state[name] = st
        elif st.sub is not None:
            self.destroy_subscription(st.sub)
        st.request = request
        st.sub = self.create_subscription(st.cls, name, lambda data, info, st=st:
                                          self._on_message(st, data, info),
                                          qosmod.to_rclpy(request), raw=True)
        self.get_logger().info(f"subscribed {name} ({type_name}, {request['reliability']}, "
                               f"{request['durability']}{'; ' + note if note else ''})")
        return st

    def _offers(self, st: _Topic) -> tuple[list[dict[str, Any]], str]:
        pubs = [p for p in self.get_publishers_info_by_topic(st.name)
                if p.topic_type == st.type_name]
        offers = [qosmod.from_rclpy(p.qos_profile) for p in pubs]
        type_hash = str(pubs[0].topic_type_hash) if pubs and pubs[0].topic_type_hash else ""
        return offers, type_hash

    def _on_message(self, st: _Topic, data: bytes, info: dict) -> None:
        if st.channel is None:          # the channel is written with the offers seen now
            offers, type_hash = self._offers(st)
            st.channel = self.writer.add_topic(st.name, st.type_name,
                                               qos=offers or [st.request],
                                               definition=st.definition, type_hash=type_hash)
        self.writer.write(st.channel, data, info.get("received_timestamp") or time.time_ns(),
                          info.get("source_timestamp"),
                          info.get("publication_sequence_number") or 0)

    def _wanted(self, name: str) -> bool:
        if name in self.skipped:
            return False
        if self.all_topics:
            return not any(part.startswith("_") for part in name.split("/"))  # hidden topics
        return name in self.topics

    def _discover(self) -> None:
        for name, types in self.get_topic_names_and_types():
            if not types or not self._wanted(name):
                continue
            st = self.state.get(name)
            if st is not None and st.adapted:
                continue
            endpoints = self.get_publishers_info_by_topic(name)
            published = [t for t in types if any(p.topic_type == t for p in endpoints)]
            if not published:
                continue  # only subscribers so far: wait for a publisher and its QoS offer
            type_name = st.type_name if st is not None and st.type_name in published \
                else published[0]
            pubs = [p for p in endpoints if p.topic_type == type_name]
            offers = [qosmod.from_rclpy(p.qos_profile) for p in pubs]
            request = qosmod.request_for_offers(offers, self.depth)
            if st is None or st.type_name != type_name or any(
                    st.request[k] != request[k] for k in ("reliability", "durability")):
                st = self._subscribe(name, type_name, request,
                                     note="adapted to the offers" if st is not None else "")
            if st is not None:
                st.adapted = True

    def close(self) -> None:
        """Finish the file (run_node calls this after spinning ends: SIGINT, SIGTERM)."""
        if self.writer.closed:
            return
        self.writer.close()
        counts = ", ".join(f"{c.topic} {c.count}" for c in self.writer.channels.values())
        # the context is already shut down here (SIGINT/SIGTERM): no /rosout, plain stderr
        print(f"[mcap_recorder] closed {self.output}: {self.writer.message_count} messages "
              f"({counts})", file=sys.stderr, flush=True)


def build_parser() -> argparse.ArgumentParser:
    d = RecorderParameters()
    p = argparse.ArgumentParser(prog="mcap_recorder", description=__doc__.splitlines()[0])
    p.add_argument("topics", nargs="*", help="topics to record (default: this package's graph)")
    p.add_argument("-o", "--output", default="", help="the .mcap file (default: "
                   "recording_<date>_<time>.mcap)")
    p.add_argument("-a", "--all", action="store_true", help="record every discovered topic")
    p.add_argument("--compression", choices=COMPRESSIONS, default=d.compression)
    p.add_argument("--chunk-size", type=int, default=d.chunk_size,
                   help=f"bytes (default {d.chunk_size})")
    p.add_argument("--flush-interval", type=float, default=d.flush_interval,
                   help="close the open chunk at least this often [s]")
    p.add_argument("--discovery-period", type=float, default=d.discovery_period, help="[s]")
    p.add_argument("--queue-depth", type=int, default=d.queue_depth,
                   help=f"messages each subscription holds until taken (default "
                   f"{d.queue_depth})")
    return p


def main(args: Sequence[str] | None = None) -> int:
    argv = list(sys.argv if args is None else args)
    opts = build_parser().parse_args(remove_ros_args(argv)[1:])
    if opts.output and Path(opts.output).exists():
        print(f"mcap_recorder: {opts.output} exists; not overwriting", file=sys.stderr)
        return 2
    return run_node(lambda: McapRecorder(
        opts.output, opts.topics, opts.all, compression=opts.compression,
        chunk_size=opts.chunk_size, flush_interval=opts.flush_interval,
        discovery_period=opts.discovery_period, queue_depth=opts.queue_depth), argv)


if __name__ == "__main__":
    raise SystemExit(main())
