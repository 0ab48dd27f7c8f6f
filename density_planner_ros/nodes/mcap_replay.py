"""mcap_replay: publish the messages of an MCAP bag with their recorded spacing.

``mcap_replay FILE [--rate R] [--topics T ...] [--loop] [--start S] [--duration D]``
(also ``density-planner replay``). Works for bags of :mod:`.mcap_recorder` and of rosbag2
(``ros2 bag record -s mcap``: give the ``.mcap`` file or the bag directory).

* Messages go out in log-time (receive-time) order, spaced as recorded divided by
  ``rate``, as the recorded CDR bytes (no decode / re-encode).
* Each topic's publisher gets the QoS the recorded publishers offered (channel metadata
  ``offered_qos_profiles``, rosbag2's adaptation: history keep_last with the recorded depth,
  or 10 when the recording could not know it): a latched (transient local) topic stays
  latched, so a subscriber that joins later still gets its last message(s).
* ``--start S`` skips the first S seconds of the bag; the last message before S of every
  latched topic is published first, so the state the stack saw at S (the scenario, the
  current plan) is there. ``--duration D`` stops D seconds of bag time after the start
  (past the bag's end: plays to the end). Every time flag must be a finite number of at
  most :data:`MAX_SECONDS` (int64 nanoseconds), ``--start`` at most the bag's length, and
  ``--rate`` in [:data:`MIN_RATE`, :data:`MAX_RATE`]; anything else exits 2 with one line.
* ``--loop`` repeats until SIGINT; ``--delay`` waits before the first message (publishers
  need discovery before subscribers match); ``--wait-for-subscribers T`` waits up to T s
  until every replayed topic has a subscriber; ``--linger`` keeps the publishers alive after
  the last message (latched topics stay available; negative: until SIGINT).

Topics whose message type is not installed are skipped with a warning (rclpy needs the
type support to publish). A cut-short or corrupted file is replayed as far as it is
readable (complete chunks whose CRC holds), with a warning saying what is wrong; a file
that is not MCAP at all is refused. Exit status 0 (also after Ctrl-C / SIGTERM), 2 for bad
input.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

from density_planner_ros.bag import qos as qosmod
from density_planner_ros.bag.reader import BagReader, RawMessage, TopicInfo


#: Longest time a flag may give [s]: what int64 nanoseconds hold (about 292 years).
MAX_SECONDS = (2**63 - 1) // 1_000_000_000
#: Playback speed factors accepted by ``--rate``.
MIN_RATE, MAX_RATE = 1e-6, 1e6


@dataclass
class ReplayOptions:
    path: str
    rate: float = 1.0
    topics: list[str] | None = None
    loop: bool = False
    start: float = 0.0
    duration: float | None = None
    delay: float = 0.5
    linger: float = 0.0
    latched_state: bool = True
    quiet: bool = False
    wait_for_subscribers: float = 0.0

    def validate(self) -> None:
        """Refuse (ValueError, one line) what cannot be replayed: non-finite numbers, a rate
        outside [MIN_RATE, MAX_RATE], negative times, and times beyond :data:`MAX_SECONDS`
        (int64 nanoseconds). ``--start`` beyond the bag's end is refused when the bag is
        opened (:class:`Replayer`)."""
        for flag, v in (("--rate", self.rate), ("--start", self.start),
                        ("--duration", self.duration), ("--delay", self.delay),
                        ("--linger", self.linger),
                        ("--wait-for-subscribers", self.wait_for_subscribers)):
            if v is not None and (isinstance(v, bool) or not math.isfinite(v)):
                raise ValueError(f"{flag} must be a finite number, got {v}")
        if not MIN_RATE <= self.rate <= MAX_RATE:
            raise ValueError(f"--rate must be in [{MIN_RATE:g}, {MAX_RATE:g}], got {self.rate:g}")
        if self.start < 0:
            raise ValueError("--start must be >= 0")
        if self.duration is not None and self.duration <= 0:
            raise ValueError("--duration must be > 0")
        if self.delay < 0:
            raise ValueError("--delay must be >= 0")
        if self.wait_for_subscribers < 0:
            raise ValueError("--wait-for-subscribers must be >= 0")
        for flag, v in (("--start", self.start), ("--duration", self.duration),
                        ("--delay", self.delay), ("--linger", self.linger),
                        ("--wait-for-subscribers", self.wait_for_subscribers)):
            if v is not None and abs(v) > MAX_SECONDS:
                raise ValueError(f"{flag} {v:g} s is beyond the limit of {MAX_SECONDS:.4g} s "
                                 "(int64 nanoseconds)")


@dataclass
class ReplayStats:
    published: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    skipped_topics: dict[str, str] = field(default_factory=dict)
    loops: int = 0
    wall_s: float = 0.0
    bag_s: float = 0.0
    max_lateness_ms: float = 0.0
    acked_s: float = 0.0
    interrupted: bool = False
    bag_complete: bool = True
    bag_problem: str = ""          # what is wrong with a cut-short or corrupted file

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def resolve_bag(path: str | Path) -> Path:
    """A ``.mcap`` file, or the single ``.mcap`` of a rosbag2 bag directory."""
    p = Path(path)
    if p.is_dir():
        files = sorted(p.glob("*.mcap"))
        if not files:
            raise FileNotFoundError(f"{p} holds no .mcap file")
        if len(files) > 1:
            raise ValueError(f"{p} holds {len(files)} .mcap files (split bags): give one")
        return files[0]
    if not p.is_file():
        raise FileNotFoundError(f"bag {p} does not exist")
    return p


class Replayer:
    """Publishes a bag on a node; :meth:`run` blocks until done, stop() ends it early."""

    def __init__(self, node: Any, options: ReplayOptions):
        from density_planner_ros.nodes.mcap_recorder import message_class
        options.validate()
        self.node = node
        self.opts = options
        self.reader = BagReader(resolve_bag(options.path))
        self.stop_event = threading.Event()
        self.stats = ReplayStats()
        if not self.reader.complete:
            scan = self.reader.scan_result
            self.stats.bag_complete = False
            self.stats.bag_problem = (scan.describe() if scan is not None else "") or \
                "no valid summary"
            self._log(f"{self.reader.path} is cut short or damaged ({self.stats.bag_problem}): "
                      f"replaying its {self.reader.message_count} readable messages", warn=True)
        wanted = set(options.topics) if options.topics else None
        if wanted is not None:
            unknown = wanted - set(self.reader.topics)
            if unknown:
                raise ValueError(f"topics not in the bag: {sorted(unknown)}; it has "
                                 f"{sorted(self.reader.topics)}")
        self.publishers: dict[str, Any] = {}
        self.topic_info: dict[str, TopicInfo] = {}
        for name, info in self.reader.topics.items():
            if wanted is not None and name not in wanted:
                continue
            if info.message_encoding != "cdr":
                self.stats.skipped_topics[name] = f"message encoding {info.message_encoding!r}"
                continue
            try:
                cls = message_class(info.msgtype)
            except (ImportError, AttributeError, ValueError) as exc:
                self.stats.skipped_topics[name] = f"type {info.msgtype} not installed ({exc})"
                continue
            offer = qosmod.offer_for_replay(info.qos)
            self.publishers[name] = node.create_publisher(cls, name, qosmod.to_rclpy(offer))
            self.topic_info[name] = info
        for name, why in self.stats.skipped_topics.items():
            self._log(f"skipping {name}: {why}", warn=True)
        self.bag_start = self.reader.start_time or 0
        if options.start > self.reader.duration_s:
            raise ValueError(f"--start {options.start:g} s is beyond the end of the bag "
                             f"({self.reader.duration_s:.3f} s long)")
        self.window_start = self.bag_start + int(round(options.start * 1e9))
        # a duration past the bag's end plays to the end
        self.window_end = None if options.duration is None else \
            self.window_start + int(round(options.duration * 1e9))
        if self.window_end is not None and self.reader.end_time is not None and \
                self.window_end > self.reader.end_time:
            self.window_end = None

    def _log(self, text: str, warn: bool = False) -> None:
        if self.opts.quiet and not warn:
            return
        # rclpy ties a severity to each call site: one call per severity
        if warn:
            self.node.get_logger().warning(text)
        else:
            self.node.get_logger().info(text)

    def stop(self) -> None:
        self.stop_event.set()

    def _ok(self) -> bool:
        return not self.stop_event.is_set() and self.node.context.ok()

    def _sleep_until(self, target: float) -> bool:
        while True:
            if not self._ok():
                return False
            left = target - time.monotonic()
            if left <= 0:
                return True
            if left > 0.003:
                self.stop_event.wait(min(left - 0.002, 0.05))
            # last ~2 ms: spin on the clock (sleep granularity would add jitter)

    def _publish(self, msg: RawMessage) -> bool:
        try:
            self.publishers[msg.topic].publish(msg.data)
        except Exception:  # context shut down between the check and the call
            if not self._ok():
                return False
            raise
        self.stats.published += 1
        self.stats.per_topic[msg.topic] = self.stats.per_topic.get(msg.topic, 0) + 1
        return True

    def latched_before_start(self) -> list[RawMessage]:
        """The last message before the window of every latched topic (keep-last depth)."""
        if self.window_start <= self.bag_start or not self.opts.latched_state:
            return []
        latched = {n for n, i in self.topic_info.items() if i.latched}
        if not latched:
            return []
        keep: dict[str, list[RawMessage]] = {}
        for m in self.reader.messages(latched, None, self.window_start):
            depth = qosmod.offer_for_replay(self.topic_info[m.topic].qos)["depth"]
            buf = keep.setdefault(m.topic, [])
            buf.append(m)
            del buf[:-depth]
        return sorted((m for buf in keep.values() for m in buf), key=lambda m: m.log_time)

    def run(self) -> ReplayStats:
        topics = list(self.publishers)
        t_begin = time.monotonic()
        if not topics:
            self._log("nothing to replay", warn=True)
            return self.stats
        self._log(f"replaying {self.reader.path} ({len(topics)} topics, rate "
                  f"{self.opts.rate:g}, start {self.opts.start:g} s"
                  + (f", duration {self.opts.duration:g} s" if self.opts.duration else "")
                  + (", loop" if self.opts.loop else "") + ")")
        if self.opts.wait_for_subscribers > 0:
            deadline = time.monotonic() + self.opts.wait_for_subscribers
            while self._ok() and time.monotonic() < deadline and any(
                    p.get_subscription_count() == 0 for p in self.publishers.values()):
                self.stop_event.wait(0.02)
            missing = [t for t, p in self.publishers.items() if p.get_subscription_count() == 0]
            if missing:
                self._log(f"no subscriber after {self.opts.wait_for_subscribers:g} s on "
                          f"{missing}; starting anyway", warn=True)
        if self.opts.delay > 0 and not self._sleep_until(time.monotonic() + self.opts.delay):
            self.stats.interrupted = True
            return self._finish(t_begin)
        for m in self.latched_before_start():
            if not self._publish(m):
                self.stats.interrupted = True
                return self._finish(t_begin)
        while True:
            t0 = time.monotonic()
            last = self.window_start
            for m in self.reader.messages(topics, self.window_start, self.window_end):
                target = t0 + (m.log_time - self.window_start) * 1e-9 / self.opts.rate
                if not self._sleep_until(target) or not self._publish(m):
                    self.stats.interrupted = True
                    return self._finish(t_begin)
                late = (time.monotonic() - target) * 1e3
                self.stats.max_lateness_ms = max(self.stats.max_lateness_ms, late)
                last = m.log_time
            self.stats.bag_s += (last - self.window_start) * 1e-9
            self.stats.loops += 1
            if not self.opts.loop or not self._ok():
                break
        return self._finish(t_begin)

    def _finish(self, t_begin: float) -> ReplayStats:
        from rclpy.duration import Duration
        t_acks = time.monotonic() - t_begin
        # let reliable subscribers get the tail (an ack may wait for a DDS heartbeat: bounded)
        budget_end = time.monotonic() + 0.5
        for pub in self.publishers.values():
            left = budget_end - time.monotonic()
            if left <= 0 or not self.node.context.ok():
                break
            try:
                pub.wait_for_all_acked(Duration(nanoseconds=int(min(left, 0.2) * 1e9)))
            except Exception:
                pass
        self.stats.wall_s = time.monotonic() - t_begin
        self.stats.acked_s = self.stats.wall_s - t_acks
        if self.opts.linger and self._ok():
            how_long = "ever (Ctrl-C ends)" if self.opts.linger < 0 else f"{self.opts.linger:g} s"
            self._log(f"done; keeping the publishers for {how_long}")
            end = float("inf") if self.opts.linger < 0 else time.monotonic() + self.opts.linger
            while self._ok() and time.monotonic() < end:
                self.stop_event.wait(0.1)
        return self.stats


def replay(options: ReplayOptions, args: Sequence[str] | None = None,
           domain_id: int | None = None) -> ReplayStats:
    """Run a replay in this process; the executor spins on a thread joined before shutdown.

    Uses rclpy's default context (its SIGINT/SIGTERM handlers end the replay) unless that
    is already initialized in this process, then a private context (stop via Ctrl-C is then
    up to the caller)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.utilities import get_default_context
    context = get_default_context() if not rclpy.ok() else rclpy.Context()
    kwargs = {"domain_id": domain_id} if domain_id is not None else {}
    rclpy.init(args=list(args) if args is not None else None, context=context, **kwargs)
    node = None
    executor = None
    spinner = None
    try:
        node = rclpy.create_node("mcap_replay", context=context)
        replayer = Replayer(node, options)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)

        def spin() -> None:
            try:
                while context.ok() and not replayer.stop_event.is_set():
                    executor.spin_once(timeout_sec=0.1)
            except (ExternalShutdownException, KeyboardInterrupt):
                pass
            except Exception:
                if context.ok():
                    raise

        spinner = threading.Thread(target=spin, name="mcap_replay_spin", daemon=True)
        spinner.start()
        try:
            stats = replayer.run()
        except KeyboardInterrupt:
            replayer.stats.interrupted = True
            stats = replayer.stats
        replayer.stop()
        return stats
    finally:
        if spinner is not None:
            spinner.join(timeout=5.0)
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        context.try_shutdown()


def build_parser(prog: str = "mcap_replay") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    add_arguments(p)
    return p


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help=".mcap file or rosbag2 bag directory")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor")
    p.add_argument("--topics", nargs="+", default=None, help="only these topics")
    p.add_argument("--loop", action="store_true", help="repeat until Ctrl-C")
    p.add_argument("--start", type=float, default=0.0, help="skip this many bag seconds")
    p.add_argument("--duration", type=float, default=None, help="bag seconds to play")
    p.add_argument("--delay", type=float, default=0.5,
                   help="wait this long before the first message [s] (discovery)")
    p.add_argument("--linger", type=float, default=0.0, help="keep publishing latched topics "
                   "this long after the end [s]; negative: until Ctrl-C")
    p.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="TIMEOUT",
                   help="before starting, wait up to TIMEOUT s until every replayed topic has "
                        "a subscriber")
    p.add_argument("--no-latched-state", action="store_true", help="with --start: do not "
                   "publish the last latched messages before the start")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--json", action="store_true", help="print the statistics as JSON")


def options_from_args(a: argparse.Namespace) -> ReplayOptions:
    return ReplayOptions(a.file, a.rate, a.topics, a.loop, a.start, a.duration, a.delay,
                         a.linger, not a.no_latched_state, a.quiet, a.wait_for_subscribers)


def stats_text(s: ReplayStats) -> str:
    topics = ", ".join(f"{t} {n}" for t, n in s.per_topic.items())
    return (f"published {s.published} messages ({topics}) in {s.wall_s:.2f} s wall, "
            f"{s.bag_s:.2f} s of bag, {s.loops} pass(es), max lateness "
            f"{s.max_lateness_ms:.1f} ms" + (" (interrupted)" if s.interrupted else "")
            + ("" if s.bag_complete else f"; the bag is cut short or damaged: {s.bag_problem}"))


def main(args: Sequence[str] | None = None) -> int:
    from rclpy.utilities import remove_ros_args
    argv = list(sys.argv if args is None else args)
    a = build_parser().parse_args(remove_ros_args(argv)[1:])
    try:
        opts = options_from_args(a)
        opts.validate()
        stats = replay(opts, argv)
    except (ValueError, FileNotFoundError) as exc:
        print(f"mcap_replay: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(stats.to_dict()) if a.json else stats_text(stats), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
