"""``offered_qos_profiles``: QoS profiles as rosbag2 stores them (YAML), without ROS.

A profile is a plain dict in rosbag2's metadata version 9 layout (what Jazzy writes)::

    history: keep_last | keep_all | system_default | unknown
    depth: 10
    reliability: reliable | best_effort | system_default | best_available | unknown
    durability: transient_local | volatile | system_default | best_available | unknown
    deadline: {sec: 9223372036854775807, nsec: 999999999}     # infinite
    lifespan: {sec: ..., nsec: ...}
    liveliness: automatic | manual_by_topic | system_default | best_available | unknown
    liveliness_lease_duration: {sec: ..., nsec: ...}
    avoid_ros_namespace_conventions: false

:func:`parse_qos` also reads version <= 8 files (integer enums, as Humble's rosbag2 and
rosbags' v8 writer store them). :func:`to_rclpy` / :func:`from_rclpy` convert to and from
``rclpy.qos.QoSProfile`` (rclpy is imported only there).
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import yaml

#: RMW_DURATION_INFINITE as rmw_time_t {sec, nsec}.
INFINITE = {"sec": 9223372036854775807, "nsec": 999999999}
_INT64_MAX = 2**63 - 1

# enum value (rmw/rclpy numbering) -> rmw string
HISTORY = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}
RELIABILITY = {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown",
               4: "best_available"}
DURABILITY = {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown",
              4: "best_available"}
LIVELINESS = {0: "system_default", 1: "automatic", 2: "manual_by_node", 3: "manual_by_topic",
              4: "unknown", 5: "best_available"}
_POLICIES = {"history": HISTORY, "reliability": RELIABILITY, "durability": DURABILITY,
             "liveliness": LIVELINESS}
_DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")

#: rosbag2's default history depth for a replayed topic whose recorded depth is unknown
#: (remote endpoints report history "unknown", depth 0: DDS discovery does not carry it).
DEFAULT_DEPTH = 10


def profile(history: str = "keep_last", depth: int = 10, reliability: str = "reliable",
            durability: str = "volatile", liveliness: str = "automatic") -> dict[str, Any]:
    """A version-9 profile dict with infinite deadline, lifespan and lease."""
    return {"history": history, "depth": int(depth), "reliability": reliability,
            "durability": durability, "deadline": dict(INFINITE), "lifespan": dict(INFINITE),
            "liveliness": liveliness, "liveliness_lease_duration": dict(INFINITE),
            "avoid_ros_namespace_conventions": False}


def _policy(kind: str, value: Any) -> str:
    table = _POLICIES[kind]
    if isinstance(value, bool):
        raise ValueError(f"{kind}: {value!r} is not a QoS policy")
    if isinstance(value, int):
        return table.get(value, "unknown")
    s = str(value).strip().lower()
    return s if s in table.values() else "unknown"


def _duration(value: Any) -> dict[str, int]:
    if not isinstance(value, Mapping):
        return dict(INFINITE)
    sec, nsec = int(value.get("sec", 0)), int(value.get("nsec", 0))
    # Foxy-era "infinite" spellings (rosbag2_storage qos.cpp) -> RMW_DURATION_INFINITE
    if (sec, nsec) in ((0x7FFFFFFF, 0xFFFFFFFF), (0x7FFFFFFF, 0x7FFFFFFF)) or \
            sec * 1_000_000_000 + nsec >= _INT64_MAX:
        return dict(INFINITE)
    return {"sec": sec, "nsec": nsec}


def normalize(item: Mapping[str, Any]) -> dict[str, Any]:
    """One profile in the version-9 layout, whatever version it was written in."""
    out = profile()
    for kind in _POLICIES:
        if kind in item:
            out[kind] = _policy(kind, item[kind])
    out["depth"] = int(item.get("depth", 0) or 0)
    for kind in _DURATIONS:
        if kind in item:
            out[kind] = _duration(item[kind])
    out["avoid_ros_namespace_conventions"] = bool(item.get("avoid_ros_namespace_conventions",
                                                           False))
    return out


def parse_qos(text: str | Sequence[Mapping[str, Any]] | None) -> list[dict[str, Any]]:
    """Profiles of an ``offered_qos_profiles`` value (YAML text or already-parsed list)."""
    if text is None or (isinstance(text, str) and not text.strip()):
        return []
    items = yaml.safe_load(text) if isinstance(text, str) else text
    if items is None:
        return []
    if not isinstance(items, list):
        raise ValueError("offered_qos_profiles must be a YAML list of profiles")
    return [normalize(i) for i in items if isinstance(i, Mapping)]


def dump_qos(profiles: Sequence[Mapping[str, Any]]) -> str:
    """rosbag2 (version 9) YAML text of a list of profiles."""
    if not profiles:
        return ""
    return yaml.safe_dump([normalize(p) for p in profiles], sort_keys=False,
                          default_flow_style=False).rstrip("\n")


# ----------------------------------------------------------------- rclpy
def _ns_to_time(ns: int) -> dict[str, int]:
    if ns >= _INT64_MAX or ns < 0:
        return dict(INFINITE)
    return {"sec": int(ns // 1_000_000_000), "nsec": int(ns % 1_000_000_000)}


def from_rclpy(qos: Any) -> dict[str, Any]:
    """Profile dict of an ``rclpy.qos.QoSProfile`` (e.g. ``TopicEndpointInfo.qos_profile``)."""
    return {
        "history": HISTORY.get(int(qos.history), "unknown"),
        "depth": int(qos.depth),
        "reliability": RELIABILITY.get(int(qos.reliability), "unknown"),
        "durability": DURABILITY.get(int(qos.durability), "unknown"),
        "deadline": _ns_to_time(int(qos.deadline.nanoseconds)),
        "lifespan": _ns_to_time(int(qos.lifespan.nanoseconds)),
        "liveliness": LIVELINESS.get(int(qos.liveliness), "unknown"),
        "liveliness_lease_duration": _ns_to_time(int(qos.liveliness_lease_duration.nanoseconds)),
        "avoid_ros_namespace_conventions": bool(qos.avoid_ros_namespace_conventions),
    }


def is_latched(profiles: Sequence[Mapping[str, Any]]) -> bool:
    """True when every offer is transient local (rosbag2's rule for requesting latching)."""
    return bool(profiles) and all(normalize(p)["durability"] == "transient_local"
                                  for p in profiles)


def request_for_offers(profiles: Sequence[Mapping[str, Any]], depth: int = 100
                       ) -> dict[str, Any]:
    """Subscription profile that matches every offer (rosbag2's adapt_request_to_offers):
    reliable only if every publisher is reliable, transient local only if every one is."""
    ps = [normalize(p) for p in profiles]
    reliable = bool(ps) and all(p["reliability"] == "reliable" for p in ps)
    return profile("keep_last", depth, "reliable" if reliable else "best_effort",
                   "transient_local" if is_latched(ps) else "volatile")


def offer_for_replay(profiles: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Publisher profile of a replayed topic (rosbag2's adapt_offer_to_recorded_offers).

    The recorded offer when all offers agree on what matters for compatibility, with
    history keep_last and the recorded depth (or :data:`DEFAULT_DEPTH` when unknown);
    otherwise reliable + volatile. A latched (transient local) topic stays latched.
    """
    ps = [normalize(p) for p in profiles]
    if not ps:
        return profile("keep_last", DEFAULT_DEPTH, "reliable", "volatile")
    keys = ("reliability", "durability", "deadline", "liveliness", "liveliness_lease_duration")
    first = ps[0]
    if any(any(p[k] != first[k] for k in keys) for p in ps[1:]):
        return profile("keep_last", DEFAULT_DEPTH, "reliable", "volatile")
    out = dict(first)
    depth = max(p["depth"] for p in ps)
    out["history"] = "keep_all" if any(p["history"] == "keep_all" for p in ps) else "keep_last"
    out["depth"] = depth if depth > 0 else DEFAULT_DEPTH
    for kind, fallback in (("reliability", "reliable"), ("durability", "volatile"),
                           ("liveliness", "automatic")):
        if out[kind] in ("unknown", "best_available"):
            out[kind] = fallback
    return out


def to_rclpy(p: Mapping[str, Any]) -> Any:
    """``rclpy.qos.QoSProfile`` of a profile dict (imports rclpy)."""
    # local: rclpy (the bag package works without ROS)
    from rclpy.duration import Duration
    from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                           ReliabilityPolicy)
    p = normalize(p)

    def inv(table: dict[int, str], value: str) -> int:
        return next(k for k, v in table.items() if v == value)

    def dur(t: Mapping[str, int]) -> Any:
        if t == INFINITE:
            return Duration(nanoseconds=_INT64_MAX)  # rclpy's "infinite" (Duration.Infinite)
        return Duration(seconds=t["sec"], nanoseconds=t["nsec"])

    hist = p["history"] if p["history"] in ("keep_last", "keep_all", "system_default") \
        else "keep_last"
    return QoSProfile(history=HistoryPolicy(inv(HISTORY, hist)), depth=max(int(p["depth"]), 1),
                      reliability=ReliabilityPolicy(inv(RELIABILITY, p["reliability"])),
                      durability=DurabilityPolicy(inv(DURABILITY, p["durability"])),
                      deadline=dur(p["deadline"]), lifespan=dur(p["lifespan"]),
                      liveliness=LivelinessPolicy(inv(LIVELINESS, p["liveliness"])),
                      liveliness_lease_duration=dur(p["liveliness_lease_duration"]),
                      avoid_ros_namespace_conventions=p["avoid_ros_namespace_conventions"])
