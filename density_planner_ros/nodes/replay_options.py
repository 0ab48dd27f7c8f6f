"""The options of ``mcap_replay`` (:mod:`.mcap_replay`), without ROS: ``ros2 bag play``'s
flags (:mod:`.replay_arguments`) validated into :class:`ReplayOptions` with one-line errors
naming the flag as typed, the namespace move of a robot's topics, rosbag2's QoS overrides
file, the bag path of a bag directory, and the replay's statistics.
"""
from __future__ import annotations

import argparse
import math
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from density_planner_ros.bag import qos as qosmod
from density_planner_ros.graph import interfaces as ifc
import yaml


#: Longest time a flag may give [s]: what int64 nanoseconds hold (about 292 years).
MAX_SECONDS = (2**63 - 1) // 1_000_000_000
#: Playback speed factors accepted by ``--rate``.
MIN_RATE, MAX_RATE = 1e-6, 1e6
#: Highest ``--clock`` frequency [Hz].
MAX_CLOCK_HZ = 10_000.0
#: Largest ``--read-ahead-queue-size``.
MAX_READ_AHEAD = 10_000_000
#: The flag each option is named by in messages when it was not typed (rosbag2's names).
FLAG_NAMES = {"rate": "--rate", "start": "--start-offset", "duration": "--playback-duration",
              "delay": "--delay", "linger": "--linger", "clock": "--clock",
              "wait_for_subscribers": "--wait-for-subscribers",
              "read_ahead_queue_size": "--read-ahead-queue-size"}
_REMAP = re.compile(r"^[^:=\s]+:=[^:=\s]+$")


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
    exclude_topics: list[str] | None = None
    regex: str = ""
    exclude_regex: str = ""
    remap: list[str] = field(default_factory=list)
    #: publish the bag's robot under this namespace (None: the names as recorded)
    namespace: str | None = None
    read_ahead_queue_size: int = 1000
    clock: float | None = None          # Hz; None: no /clock
    clock_topics: list[str] | None = None
    clock_topics_all: bool = False
    #: topic -> partial profile dict (keys of :func:`density_planner_ros.bag.qos.profile`)
    qos_overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: rosbag2's overrides file, read into ``qos_overrides`` by :meth:`validate`
    qos_profile_overrides_path: str | None = None
    #: option -> the flag as typed (aliases: ``--start`` / ``--start-offset``, ...)
    flags: dict[str, str] = field(default_factory=dict)

    def flag(self, name: str) -> str:
        return self.flags.get(name) or FLAG_NAMES.get(name, "--" + name.replace("_", "-"))

    def validate(self) -> None:
        """Refuse (ValueError, one line) what cannot be replayed: non-finite numbers, a rate
        outside [MIN_RATE, MAX_RATE], negative times, and times beyond :data:`MAX_SECONDS`
        (int64 nanoseconds), a bad regex or remap rule. ``--start-offset`` beyond the bag's
        end is refused when the bag is opened (:class:`Replayer`)."""
        f = self.flag
        for name in ("rate", "start", "duration", "delay", "linger", "wait_for_subscribers",
                     "clock"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not math.isfinite(v)):
                raise ValueError(f"{f(name)} must be a finite number, got {v}")
        if not MIN_RATE <= self.rate <= MAX_RATE:
            raise ValueError(f"{f('rate')} must be in [{MIN_RATE:g}, {MAX_RATE:g}], got "
                             f"{self.rate:g}")
        if self.start < 0:
            raise ValueError(f"{f('start')} must be >= 0")
        if self.duration is not None and self.duration <= 0:
            raise ValueError(f"{f('duration')} must be > 0 (negative with "
                             "--playback-duration: the whole bag)")
        if self.delay < 0:
            raise ValueError(f"{f('delay')} must be >= 0")
        if self.wait_for_subscribers < 0:
            raise ValueError(f"{f('wait_for_subscribers')} must be >= 0")
        for name in ("start", "duration", "delay", "linger", "wait_for_subscribers"):
            v = getattr(self, name)
            if v is not None and abs(v) > MAX_SECONDS:
                raise ValueError(f"{f(name)} {v:g} s is beyond the limit of {MAX_SECONDS:.4g} s "
                                 "(int64 nanoseconds)")
        if self.clock is not None and not 0 < self.clock <= MAX_CLOCK_HZ:
            raise ValueError(f"{f('clock')} must be in (0, {MAX_CLOCK_HZ:g}] Hz, got "
                             f"{self.clock:g}")
        if isinstance(self.read_ahead_queue_size, bool) or \
                not 1 <= self.read_ahead_queue_size <= MAX_READ_AHEAD:
            raise ValueError(f"{f('read_ahead_queue_size')} must be in 1..{MAX_READ_AHEAD}, "
                             f"got {self.read_ahead_queue_size}")
        for flag, rx in (("--regex", self.regex), ("--exclude-regex", self.exclude_regex)):
            try:
                re.compile(rx)
            except re.error as exc:
                raise ValueError(f"{flag} {rx!r} is not a regular expression: {exc}") from exc
        for rule in self.remap:
            if not _REMAP.match(rule):
                raise ValueError(f"--remap {rule!r} is not a rule of the form OLD:=NEW")
        if self.qos_profile_overrides_path is not None:
            self.qos_overrides = {**load_qos_overrides(self.qos_profile_overrides_path),
                                  **self.qos_overrides}
            self.qos_profile_overrides_path = None

    @property
    def clock_enabled(self) -> bool:
        return self.clock is not None or self.clock_topics_all or bool(self.clock_topics)


def namespace_mover(topics: Iterable[str], namespace: str | None) -> Callable[[str], str]:
    """``--namespace NS``: the name a recorded topic is published under. The bag's robot
    namespace is found from its ``.../scenario`` topic (nodes/interfaces.bag_namespace);
    the topics under it (a bag recorded at the root: the package's relative topics of
    graph/interfaces.py and /tf, /tf_static, /clock, which the bringup remaps into a
    namespace) move to NS, global ones (/diagnostics, ...) stay. None:
    every name as recorded, as ``ros2 bag play`` does."""
    if namespace is None:
        return lambda name: name
    topics = list(topics)
    recorded = ifc.bag_namespace(topics)           # ValueError: several robots in the bag
    target = ifc.normalize_namespace(namespace)
    own = {i.resolved() for i in ifc.TOPICS
           if not i.name.startswith("/") or i.remap_in_namespace}

    def move(name: str) -> str:
        if recorded and name.startswith(recorded + "/"):
            return target + name[len(recorded):]
        if not recorded and name in own:
            return target + name
        return name
    return move


def load_qos_overrides(path: str | Path) -> dict[str, dict[str, Any]]:
    """rosbag2's ``--qos-profile-overrides-path`` file: ``{topic: {policy: value}}`` with the
    policies history, depth, reliability, durability, deadline, lifespan, liveliness,
    liveliness_lease_duration ({sec, nsec}) and avoid_ros_namespace_conventions."""
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"--qos-profile-overrides-path {p} does not exist") from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ValueError(f"--qos-profile-overrides-path {p}: not readable YAML "
                         f"({type(exc).__name__})") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"--qos-profile-overrides-path {p}: expected a mapping of topic "
                         "names to QoS profiles")
    out: dict[str, dict[str, Any]] = {}
    choices = {"history": qosmod.HISTORY, "reliability": qosmod.RELIABILITY,
               "durability": qosmod.DURABILITY, "liveliness": qosmod.LIVELINESS}
    for topic, prof in data.items():
        if not isinstance(prof, dict):
            raise ValueError(f"--qos-profile-overrides-path {p}: the profile of {topic} is "
                             "not a mapping")
        entry: dict[str, Any] = {}
        for key, value in prof.items():
            where = f"--qos-profile-overrides-path {p}: {topic}: {key}"
            if key in choices:
                v = str(value).strip().lower()
                if v not in choices[key].values() or v == "unknown":
                    raise ValueError(f"{where} must be one of "
                                     f"{sorted(set(choices[key].values()) - {'unknown'})}, "
                                     f"got {value!r}")
                entry[key] = v
            elif key in ("deadline", "lifespan", "liveliness_lease_duration"):
                if not isinstance(value, dict) or set(value) != {"sec", "nsec"} or any(
                        isinstance(x, bool) or not isinstance(x, int) or x < 0
                        for x in value.values()):
                    raise ValueError(f"{where} must be {{sec: S, nsec: N}} with integers "
                                     ">= 0")
                entry[key] = {"sec": int(value["sec"]), "nsec": int(value["nsec"])}
            elif key == "depth":
                if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                    raise ValueError(f"{where} must be an integer >= 0")
                entry[key] = value
            elif key == "avoid_ros_namespace_conventions":
                if not isinstance(value, bool):
                    raise ValueError(f"{where} must be true or false")
                entry[key] = value
            else:
                raise ValueError(f"--qos-profile-overrides-path {p}: unexpected key {key!r} "
                                 f"for the QoS profile of {topic}")
        out[str(topic)] = entry
    return out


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
    clock_published: int = 0       # /clock messages (--clock, --clock-topics)
    clock_first_ns: int | None = None
    clock_last_ns: int | None = None
    remapped: dict[str, str] = field(default_factory=dict)   # bag topic -> published name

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


def _negative_is_none(value: float | None) -> float | None:
    return None if value is not None and math.isfinite(value) and value < 0 else value


def options_from_args(a: argparse.Namespace) -> ReplayOptions:
    """ReplayOptions of parsed arguments (checked, and the overrides file read, by
    :meth:`ReplayOptions.validate`)."""
    flags = dict(getattr(a, "flags_given", None) or {})
    duration = a.duration
    if flags.get("duration") == "--playback-duration":
        duration = _negative_is_none(duration)      # rosbag2: negative = the whole bag
    return ReplayOptions(a.file, a.rate, a.topics, a.loop, a.start, duration, a.delay,
                         a.linger, not a.no_latched_state, a.quiet, a.wait_for_subscribers,
                         exclude_topics=a.exclude_topics, regex=a.regex,
                         exclude_regex=a.exclude_regex, remap=list(a.remap or []),
                         namespace=a.namespace, read_ahead_queue_size=a.read_ahead_queue_size, clock=a.clock,
                         clock_topics=a.clock_topics, clock_topics_all=a.clock_topics_all,
                         qos_profile_overrides_path=a.qos_profile_overrides_path,
                         flags=flags)


def stats_text(s: ReplayStats) -> str:
    topics = ", ".join(f"{t} {n}" for t, n in s.per_topic.items())
    return (f"published {s.published} messages ({topics}) in {s.wall_s:.2f} s wall, "
            f"{s.bag_s:.2f} s of bag, {s.loops} pass(es), max lateness "
            f"{s.max_lateness_ms:.1f} ms" + (" (interrupted)" if s.interrupted else "")
            + (f"; /clock {s.clock_published} messages, bag time "
               f"{s.clock_first_ns * 1e-9:.3f} .. {s.clock_last_ns * 1e-9:.3f} s"
               if s.clock_published else "")
            + (f"; remapped {', '.join(f'{a} -> {b}' for a, b in s.remapped.items())}"
               if s.remapped else "")
            + ("" if s.bag_complete else f"; the bag is cut short or damaged: {s.bag_problem}"))


def split_ros_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """(the program's own arguments, the program name + its ``--ros-args ... [--]``
    sections). Unlike rclpy's ``remove_ros_args`` this keeps ``OLD:=NEW`` words outside the
    sections (``--remap``'s rules; rcl would take them for deprecated remappings)."""
    own: list[str] = []
    ros: list[str] = list(argv[:1])
    inside = False
    for word in argv[1:]:
        if inside:
            if word == "--":
                inside = False
            else:
                ros.append(word)
        elif word == "--ros-args":
            inside = True
            ros.append(word)
        else:
            own.append(word)
    return own, ros
