"""mcap_replay: publish the messages of an MCAP bag with their recorded spacing.

``mcap_replay FILE [--rate R] [--topics T ...] [--loop] [--start-offset S]
[--playback-duration D] [--clock [HZ]] [--remap OLD:=NEW ...] ...`` (also
``density-planner replay``), with ``ros2 bag play``'s flag names (rosbag2, Jazzy). Works
for bags of :mod:`.mcap_recorder` and of rosbag2 (``ros2 bag record -s mcap``: give the
``.mcap`` file or the bag directory).

* Messages go out in log-time (receive-time) order, spaced as recorded divided by
  ``--rate``/``-r``, as the recorded CDR bytes (no decode / re-encode). A reader thread
  keeps up to ``--read-ahead-queue-size`` messages decoded from the file ahead of the
  publisher (rosbag2's read-ahead queue), so opening a chunk does not delay a message.
* Each topic's publisher gets the QoS the recorded publishers offered (channel metadata
  ``offered_qos_profiles``, rosbag2's adaptation: history keep_last with the recorded depth,
  or 10 when the recording could not know it): a latched (transient local) topic stays
  latched, so a subscriber that joins later still gets its last message(s).
  ``--qos-profile-overrides-path FILE`` replaces policies per topic (rosbag2's file:
  ``/topic: {reliability: best_effort, durability: volatile, depth: 5, history: keep_last,
  deadline: {sec: 1, nsec: 0}, ...}``).
* ``--topics``, ``--regex``/``-e`` (full match), ``--exclude-topics``,
  ``--exclude-regex``/``-x`` choose topics as rosbag2 does (in the list or matching the
  regex, and not excluded); ``--remap``/``-m OLD:=NEW`` renames topics (rcl remapping of
  the player node, as ``ros2 bag play`` passes them). Topics are published under their
  recorded names (a bag of a robot in namespace ``/r1`` plays ``/r1/scenario``, ...);
  ``--namespace NS`` moves that robot's topics to NS (:func:`namespace_mover`).
* ``--clock [HZ]`` (40 Hz without a value) publishes rosgraph_msgs/Clock on ``/clock``
  (best effort, keep last 1: rclcpp's ClockQoS) with the bag's time: the start of the
  window while waiting, then ``window start + rate x wall time since the pass began`` (a
  message goes out when the clock reads its log time), stopping at the end of the window
  (the bag's last message, or the end of ``--playback-duration``) and staying there until
  the player exits; each loop jumps back. The bag's own ``/clock`` is not replayed then.
  ``--clock-topics T ...`` / ``--clock-topics-all`` publish a ``/clock`` update with the
  message's log time just before each message of those topics (of every topic).
* ``--start-offset S`` skips the first S seconds of the bag; the last message before S of
  every latched topic is published first, so the state the stack saw at S (the scenario,
  the current plan) is there. ``--playback-duration D`` stops D seconds of bag time after
  the start (negative: the whole bag; past the bag's end: plays to the end; the end is
  exclusive). Every time flag must be a finite number of at most :data:`MAX_SECONDS`
  (int64 nanoseconds), ``--start-offset`` at most the bag's length, and ``--rate`` in
  [:data:`MIN_RATE`, :data:`MAX_RATE`]; anything else exits 2 with one line naming the
  flag as typed.
* ``--loop``/``-l`` repeats until SIGINT; ``--delay``/``-d`` waits before each pass
  (publishers need discovery before subscribers match: default 0.5 s here, 0 in rosbag2);
  ``--wait-for-subscribers T`` waits up to T s until every replayed topic (and
  ``/clock``) has a subscriber; ``--linger`` keeps the publishers alive after the last
  message (latched topics stay available; negative: until SIGINT).

The flags of earlier versions stay as aliases: ``--start`` = ``--start-offset``,
``--duration`` = ``--playback-duration``. The flags are :mod:`.replay_arguments`', their
checks and the names above (``MAX_SECONDS``, ``namespace_mover``, ...)
:mod:`.replay_options`'.

Topics whose message type is not installed are skipped with a warning (rclpy needs the
type support to publish). A cut-short or corrupted file is replayed as far as it is
readable (complete chunks whose CRC holds), with a warning saying what is wrong; a file
that is not MCAP at all is refused. Exit status 0 (also after Ctrl-C / SIGTERM), 2 for bad
input.
"""
from __future__ import annotations

import argparse
import json
import queue
import re
import sys
import threading
import time
from typing import Any, Iterator, Sequence

from density_planner_ros.bag import qos as qosmod
from density_planner_ros.bag.reader import BagReader, RawMessage, TopicInfo
from density_planner_ros.nodes.replay_arguments import add_arguments
from density_planner_ros.nodes.replay_options import (ReplayOptions, ReplayStats, namespace_mover,
                                                      options_from_args, resolve_bag,
                                                      split_ros_args, stats_text)


class Replayer:
    """Publishes a bag on a node; :meth:`run` blocks until done, stop() ends it early."""

    def __init__(self, node: Any, options: ReplayOptions):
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
        self._create_publishers(node, options)
        self.bag_start = self.reader.start_time or 0
        if options.start > self.reader.duration_s:
            raise ValueError(f"{options.flag('start')} {options.start:g} s is beyond the end "
                             f"of the bag ({self.reader.duration_s:.3f} s long)")
        self.window_start = self.bag_start + int(round(options.start * 1e9))
        # a duration past the bag's end plays to the end
        self.window_end = None if options.duration is None else \
            self.window_start + int(round(options.duration * 1e9))
        if self.window_end is not None and self.reader.end_time is not None and \
                self.window_end > self.reader.end_time:
            self.window_end = None
        self._create_clock(node, options)

    def _create_publishers(self, node: Any, options: ReplayOptions) -> None:
        """A publisher for every selected topic whose type is installed, with the QoS its
        recorded publishers offered (and the overrides); the others named in
        ``stats.skipped_topics``."""
        from density_planner_ros.nodes.mcap_recorder import message_class   # local: rclpy
        wanted = set(options.topics) if options.topics else None
        if wanted is not None:
            unknown = wanted - set(self.reader.topics)
            if unknown:
                raise ValueError(f"topics not in the bag: {sorted(unknown)}; it has "
                                 f"{sorted(self.reader.topics)}")
        excluded = set(options.exclude_topics or ())
        if options.clock_enabled:
            excluded.add("/clock")     # rosbag2: --clock replaces the bag's own /clock
        unused = set(options.qos_overrides) - set(self.reader.topics)
        if unused:
            self._log(f"QoS overrides for topics not in the bag ignored: {sorted(unused)}",
                      warn=True)
        renamed = namespace_mover(self.reader.topics, options.namespace)
        self.publishers: dict[str, Any] = {}
        self.topic_info: dict[str, TopicInfo] = {}
        for name, info in self.reader.topics.items():
            if not self._selected(name, wanted, excluded):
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
            offer.update(options.qos_overrides.get(name, {}))
            pub = node.create_publisher(cls, renamed(name), qosmod.to_rclpy(offer))
            self.publishers[name] = pub
            self.topic_info[name] = info
            if pub.topic_name != name:
                self.stats.remapped[name] = pub.topic_name
        for name, why in self.stats.skipped_topics.items():
            self._log(f"skipping {name}: {why}", warn=True)

    def _create_clock(self, node: Any, options: ReplayOptions) -> None:
        """The ``/clock`` state and, with ``--clock``, its publisher and timer."""
        # /clock: (monotonic anchor, bag ns at the anchor) while a pass plays, else None and
        # the frozen bag time
        self._clock_lock = threading.Lock()
        self._clock_anchor: tuple[float, int] | None = None
        self._clock_frozen = self.window_start
        # the clock stops at the end of the window (the bag's last message), never beyond
        self._clock_cap = self.window_end if self.window_end is not None else \
            max(self.reader.end_time or self.window_start, self.window_start)
        self.clock_publisher = None
        self.clock_timer = None
        self.clock_topics = set(options.clock_topics or ())
        if options.clock_enabled:
            # local: rclpy and ROS message packages (usable without ROS)
            from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
            from rosgraph_msgs.msg import Clock
            self._clock_cls = Clock
            self.clock_publisher = node.create_publisher(
                Clock, "/clock", QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                                            reliability=ReliabilityPolicy.BEST_EFFORT))
            if options.clock is not None:
                self.clock_timer = node.create_timer(1.0 / options.clock, self._clock_tick)

    def _selected(self, name: str, wanted: set[str] | None, excluded: set[str]) -> bool:
        """rosbag2's topic filter: in ``--topics`` or matching ``--regex`` (all when both
        are empty), and neither in ``--exclude-topics`` nor matching ``--exclude-regex``."""
        o = self.opts
        if wanted is not None or o.regex:
            if not ((wanted is not None and name in wanted) or
                    (o.regex and re.fullmatch(o.regex, name))):
                return False
        if name in excluded or (o.exclude_regex and re.fullmatch(o.exclude_regex, name)):
            return False
        return True

    # ------------------------------------------------------------------ /clock
    def bag_now(self) -> int:
        """The player's clock in bag time [ns] (what ``--clock`` publishes)."""
        with self._clock_lock:
            anchor, frozen = self._clock_anchor, self._clock_frozen
        if anchor is None:
            return frozen
        t0, origin = anchor
        return min(origin + int((time.monotonic() - t0) * self.opts.rate * 1e9),
                   self._clock_cap)

    def _set_clock(self, anchor: tuple[float, int] | None, frozen: int | None = None) -> None:
        with self._clock_lock:
            self._clock_anchor = anchor
            if frozen is not None:
                self._clock_frozen = frozen

    def _publish_clock(self, ns: int) -> None:
        if self.clock_publisher is None:
            return
        msg = self._clock_cls()
        msg.clock.sec, msg.clock.nanosec = divmod(int(ns), 1_000_000_000)
        try:
            self.clock_publisher.publish(msg)
        except Exception:   # context shut down between the check and the call
            if self._ok():
                raise
            return
        with self._clock_lock:      # the timer (executor thread) and the player publish
            st = self.stats
            st.clock_published += 1
            st.clock_first_ns = ns if st.clock_first_ns is None else st.clock_first_ns
            st.clock_last_ns = ns

    def _clock_tick(self) -> None:
        if self._ok():
            self._publish_clock(self.bag_now())

    # ------------------------------------------------------------------ playback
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
        if self.clock_publisher is not None and (self.opts.clock_topics_all or
                                                 msg.topic in self.clock_topics):
            self._publish_clock(msg.log_time)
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

    def read_ahead(self, messages: Iterator[RawMessage]) -> Iterator[RawMessage]:
        """``messages`` read by a thread up to ``read_ahead_queue_size`` ahead (rosbag2's
        read-ahead queue): chunk decompression happens off the publishing thread."""
        size = self.opts.read_ahead_queue_size
        q: queue.Queue = queue.Queue(maxsize=size)
        end = object()
        halt = threading.Event()
        failure: list[BaseException] = []

        def put(item: Any) -> bool:
            while not halt.is_set() and not self.stop_event.is_set():
                try:
                    q.put(item, timeout=0.05)
                    return True
                except queue.Full:
                    continue
            return False

        def produce() -> None:
            try:
                for m in messages:
                    if not put(m):
                        return
            except BaseException as exc:  # handed to the consumer
                failure.append(exc)
            put(end)

        reader = threading.Thread(target=produce, name="mcap_replay_read_ahead", daemon=True)
        reader.start()
        try:
            while True:
                try:
                    item = q.get(timeout=0.05)
                except queue.Empty:
                    if not self._ok():
                        return
                    if not reader.is_alive() and q.empty():
                        break
                    continue
                if item is end:
                    break
                yield item
            if failure:
                raise failure[0]
        finally:
            halt.set()
            reader.join(timeout=2.0)

    def run(self) -> ReplayStats:
        topics = list(self.publishers)
        t_begin = time.monotonic()
        if not topics:
            self._log("nothing to replay", warn=True)
            return self.stats
        o = self.opts
        self._log(f"replaying {self.reader.path} ({len(topics)} topics, rate "
                  f"{o.rate:g}, start offset {o.start:g} s"
                  + (f", playback duration {o.duration:g} s" if o.duration else "")
                  + (", loop" if o.loop else "")
                  + (f", /clock at {o.clock:g} Hz" if o.clock is not None else "")
                  + (f", remapped {self.stats.remapped}" if self.stats.remapped else "") + ")")
        if o.wait_for_subscribers > 0:
            waited = dict(self.publishers)
            if self.clock_publisher is not None:
                waited["/clock"] = self.clock_publisher
            deadline = time.monotonic() + o.wait_for_subscribers
            while self._ok() and time.monotonic() < deadline and any(
                    p.get_subscription_count() == 0 for p in waited.values()):
                self.stop_event.wait(0.02)
            missing = [t for t, p in waited.items() if p.get_subscription_count() == 0]
            if missing:
                self._log(f"no subscriber after {o.wait_for_subscribers:g} s on "
                          f"{missing}; starting anyway", warn=True)
        first = True
        while True:
            # rosbag2: the delay comes before each pass; the clock waits at the start
            self._set_clock(None, self.window_start)
            if o.delay > 0 and not self._sleep_until(time.monotonic() + o.delay):
                self.stats.interrupted = True
                return self._finish(t_begin)
            if first:
                for m in self.latched_before_start():
                    if not self._publish(m):
                        self.stats.interrupted = True
                        return self._finish(t_begin)
                first = False
            t0 = time.monotonic()
            self._set_clock((t0, self.window_start))
            last = self.window_start
            for m in self.read_ahead(self.reader.messages(topics, self.window_start,
                                                          self.window_end)):
                target = t0 + (m.log_time - self.window_start) * 1e-9 / o.rate
                if not self._sleep_until(target) or not self._publish(m):
                    self.stats.interrupted = True
                    self._set_clock(None, self.bag_now())
                    return self._finish(t_begin)
                late = (time.monotonic() - target) * 1e3
                self.stats.max_lateness_ms = max(self.stats.max_lateness_ms, late)
                last = m.log_time
            if not self._ok():
                self.stats.interrupted = True
                self._set_clock(None, self.bag_now())
                return self._finish(t_begin)
            self._set_clock(None, max(last, self.bag_now()))
            self.stats.bag_s += (last - self.window_start) * 1e-9
            self.stats.loops += 1
            if not o.loop or not self._ok():
                break
        return self._finish(t_begin)

    def _finish(self, t_begin: float) -> ReplayStats:
        # local: rclpy (usable without ROS)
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
        if self.clock_timer is not None:
            self.clock_timer.cancel()
            if self._ok():      # the last word: the frozen end, whatever the timer's phase
                self._publish_clock(self.bag_now())
        return self.stats


def replay(options: ReplayOptions, args: Sequence[str] | None = None,
           domain_id: int | None = None) -> ReplayStats:
    """Run a replay in this process; the executor spins on a thread joined before shutdown.

    Uses rclpy's default context (its SIGINT/SIGTERM handlers end the replay) unless that
    is already initialized in this process, then a private context (stop via Ctrl-C is then
    up to the caller)."""
    # local: rclpy (replay options and bag reading work without ROS)
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.utilities import get_default_context
    context = get_default_context() if not rclpy.ok() else rclpy.Context()
    kwargs = {"domain_id": domain_id} if domain_id is not None else {}
    ros_args = list(args) if args is not None else list(sys.argv[:1])
    for rule in options.remap:          # as ros2 bag play: rcl remapping of the player node
        ros_args += ["--ros-args", "--remap", rule]
    rclpy.init(args=ros_args, context=context, **kwargs)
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



def main(args: Sequence[str] | None = None) -> int:
    argv = list(sys.argv if args is None else args)
    own, ros = split_ros_args(argv)
    a = build_parser().parse_args(own)
    try:
        opts = options_from_args(a)
        opts.validate()
        stats = replay(opts, ros)
    except (ValueError, FileNotFoundError) as exc:
        print(f"mcap_replay: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(stats.to_dict()) if a.json else stats_text(stats), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
