"""MCAP writer in rosbag2's layout (profile ``ros2``), on top of the ``mcap`` library.

* one ``ros2msg`` schema per message type, named ``pkg/msg/Type``, holding the full
  definition text with every nested dependency (:mod:`.schema`);
* one channel per topic, message encoding ``cdr``, metadata ``offered_qos_profiles``
  (rosbag2 version-9 YAML, :mod:`.qos`) and ``topic_type_hash`` when known;
* messages are raw CDR bytes, ``log_time`` = receive time, ``publish_time`` = source time;
* chunked (``chunk_size`` bytes, and at least every ``flush_interval`` seconds so a killed
  writer loses at most that much), compressed (zstd or lz4), with message indexes, chunk
  indexes, statistics, summary offsets and repeated schemas/channels in the summary;
* on :meth:`BagWriter.close` a metadata record ``rosbag2`` with ``serialized_metadata``
  (the bag's rosbag2 metadata YAML), which ``ros2 bag info/play`` read from a lone file.

Every finished chunk is flushed to the operating system at once: after SIGKILL the file
is readable up to its last complete chunk (:mod:`.reader`) and :mod:`.repair` makes it whole.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Mapping, Sequence

import yaml
from mcap.writer import CompressionType, IndexType, Writer
from mcap_ros2._dynamic import serialize_dynamic

from density_planner_ros.bag import qos as qosmod
from density_planner_ros.bag.schema import message_definition, normalize_type
from importlib.metadata import version

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE, "": CompressionType.NONE}
#: bytes of a message record besides its payload (opcode, length, channel, sequence, 2 times)
_MESSAGE_OVERHEAD = 1 + 8 + 2 + 4 + 8 + 8


def _parsed_qos(text: str) -> list[dict[str, Any]]:
    """A channel's QoS profiles for the rosbag2 metadata; [] when its text does not parse
    (a foreign or damaged channel record copied by bag-repair), as the reader does."""
    try:
        return qosmod.parse_qos(text)
    except (ValueError, TypeError, yaml.YAMLError):
        return []


def library_id() -> str:
    try:
        mcap_v = version("mcap")
    except Exception:  # pragma: no cover - metadata missing in odd installs
        mcap_v = "?"
    return f"density_planner_ros.bag (mcap-python {mcap_v})"


@dataclass
class ChannelInfo:
    id: int
    topic: str
    msgtype: str
    schema_id: int
    qos: str
    type_hash: str = ""
    count: int = 0
    metadata: dict[str, str] = field(default_factory=dict)


class BagWriter:
    """Write one ``.mcap`` file; use as a context manager or call :meth:`close`."""

    def __init__(self, path: str | Path, *, compression: str = "zstd",
                 chunk_size: int = 1 << 20, flush_interval: float = 1.0,
                 overwrite: bool = False, ros_distro: str | None = None,
                 profile: str = "ros2", library: str | None = None):
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of zstd, lz4, none; got {compression!r}")
        if chunk_size < 1024:
            raise ValueError("chunk_size must be at least 1024 bytes")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh: IO[bytes] = open(self.path, "wb" if overwrite else "xb")
        self.compression = "" if compression == "none" else compression
        self.chunk_size = int(chunk_size)
        self.flush_interval = float(flush_interval)
        self.ros_distro = ros_distro if ros_distro is not None else os.environ.get(
            "ROS_DISTRO", "jazzy")
        # chunks are closed here (size and age), never by the library: each close is flushed
        self._w = Writer(self._fh, chunk_size=1 << 62, compression=_COMPRESSION[compression],
                         index_types=IndexType.ALL, repeat_channels=True, repeat_schemas=True,
                         use_chunking=True, use_statistics=True, use_summary_offsets=True,
                         enable_crcs=True)
        self._w.start(profile=profile, library=library or library_id())
        self._fh.flush()
        self.schemas: dict[str, int] = {}          # msgtype -> schema id
        self.schema_names: dict[int, str] = {}     # schema id -> msgtype
        self.channels: dict[str, ChannelInfo] = {}  # topic -> channel
        self._by_id: dict[int, ChannelInfo] = {}
        self._encoders: dict[str, Any] = {}        # msgtype -> mcap_ros2 encoder
        self._pending = 0
        self._chunk_opened: float | None = None
        self.message_count = 0
        self.start_time: int | None = None
        self.end_time: int | None = None
        self.chunks_written = 0
        self.closed = False

    # ------------------------------------------------------------------ topics
    def add_schema(self, msgtype: str, data: bytes | str, encoding: str = "ros2msg") -> int:
        """Register a schema by name once (``pkg/msg/Type``); returns its id."""
        if msgtype in self.schemas:
            return self.schemas[msgtype]
        raw = data.encode() if isinstance(data, str) else bytes(data)
        sid = self._w.register_schema(name=msgtype, encoding=encoding, data=raw)
        self.schemas[msgtype] = sid
        self.schema_names[sid] = msgtype
        return sid

    def add_topic(self, topic: str, msgtype: str, *,
                  qos: str | Sequence[Mapping[str, Any]] | None = None,
                  definition: str | None = None, type_hash: str = "",
                  message_encoding: str = "cdr", schema_encoding: str = "ros2msg",
                  extra_metadata: Mapping[str, str] | None = None) -> int:
        """Register a topic (once) and its type's schema; returns the channel id.

        ``definition`` defaults to the installed ``.msg`` text with every dependency;
        ``qos`` is a YAML string or a list of profile dicts (the publishers' offers).
        """
        if topic in self.channels:
            return self.channels[topic].id
        if definition is None:
            msgtype = normalize_type(msgtype)
            definition = message_definition(msgtype)
        sid = self.add_schema(msgtype, definition, schema_encoding)
        qos_text = qos if isinstance(qos, str) else qosmod.dump_qos(list(qos or []))
        metadata = {"offered_qos_profiles": qos_text}
        if type_hash:
            metadata["topic_type_hash"] = type_hash
        metadata.update(extra_metadata or {})
        return self.add_channel(topic, msgtype, sid, metadata, message_encoding)

    def add_channel(self, topic: str, msgtype: str, schema_id: int, metadata: Mapping[str, str],
                    message_encoding: str = "cdr") -> int:
        """Register a channel verbatim (no lookups; a topic may get several channels)."""
        meta = {str(k): str(v) for k, v in metadata.items()}
        cid = self._w.register_channel(topic=topic, message_encoding=message_encoding,
                                       schema_id=schema_id, metadata=meta)
        info = ChannelInfo(cid, topic, msgtype, schema_id, meta.get("offered_qos_profiles", ""),
                           meta.get("topic_type_hash", ""), 0, meta)
        self.channels.setdefault(topic, info)
        self._by_id[cid] = info
        return cid

    def add_attachment(self, name: str, data: bytes, media_type: str = "application/octet-stream",
                       log_time: int | None = None, create_time: int | None = None) -> None:
        self.flush()
        now = time.time_ns()
        self._w.add_attachment(create_time=create_time if create_time is not None else now,
                               log_time=log_time if log_time is not None else now, name=name,
                               media_type=media_type, data=data)

    # ------------------------------------------------------------------ messages
    def write(self, topic: str | int, data: bytes, log_time: int,
              publish_time: int | None = None, sequence: int = 0) -> None:
        """Append one serialized (CDR) message; times in ns since the epoch."""
        info = self._by_id[topic] if isinstance(topic, int) else self.channels[topic]
        log_time = int(log_time)
        publish_time = log_time if publish_time is None else int(publish_time)
        self._w.add_message(channel_id=info.id, log_time=log_time, data=data,
                            publish_time=publish_time, sequence=int(sequence) & 0xFFFFFFFF)
        info.count += 1
        self.message_count += 1
        self.start_time = log_time if self.start_time is None else min(self.start_time, log_time)
        self.end_time = log_time if self.end_time is None else max(self.end_time, log_time)
        self._pending += len(data) + _MESSAGE_OVERHEAD
        if self._chunk_opened is None:
            self._chunk_opened = time.monotonic()
        if self._pending >= self.chunk_size:
            self.flush()
        else:
            self.maybe_flush()

    def write_message(self, topic: str, msg: Any, log_time: int | None = None,
                      publish_time: int | None = None) -> None:
        """Serialize a typed ROS message with rclpy and write it (registers the topic)."""
        # local: rclpy (the bag package works without ROS)
        from rclpy.serialization import serialize_message
        if topic not in self.channels:
            mod = type(msg).__module__.split(".")[0]
            self.add_topic(topic, f"{mod}/msg/{type(msg).__name__}",
                           qos=[qosmod.profile()])
        now = time.time_ns() if log_time is None else log_time
        self.write(topic, serialize_message(msg), now, publish_time)

    def write_fields(self, topic: str, msgtype: str, fields: Mapping[str, Any], log_time: int,
                     publish_time: int | None = None) -> None:
        """Encode a message given as nested plain fields (dicts, lists, numbers; missing
        fields take their defaults) with ``mcap_ros2`` from the type's schema text and write
        it: no ROS runtime, for writers in the ROS-free core (registers the topic)."""
        if topic not in self.channels:
            self.add_topic(topic, msgtype, qos=[qosmod.profile()])
        info = self.channels[topic]
        encoder = self._encoders.get(info.msgtype)
        if encoder is None:
            text = message_definition(info.msgtype)
            encoder = serialize_dynamic(info.msgtype, text)[info.msgtype]
            self._encoders[info.msgtype] = encoder
        self.write(topic, encoder(fields), log_time, publish_time)

    def maybe_flush(self) -> bool:
        """Close the open chunk if it is older than ``flush_interval``; True if it did."""
        if self._chunk_opened is not None and \
                time.monotonic() - self._chunk_opened >= self.flush_interval:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Close the open chunk (with its message indexes) and hand it to the OS."""
        if self.closed:
            return
        if self._pending:
            self.chunks_written += 1
        self._w.flush()
        self._pending = 0
        self._chunk_opened = None

    # ------------------------------------------------------------------ closing
    def rosbag2_metadata(self) -> dict[str, Any]:
        """The bag's rosbag2 metadata (version 9), as ``ros2 bag info`` shows it."""
        start = self.start_time or 0
        duration = (self.end_time - start) if self.end_time is not None else 0
        topics = [{"topic_metadata": {"name": c.topic, "type": c.msgtype,
                                      "serialization_format": "cdr",
                                      "offered_qos_profiles": _parsed_qos(c.qos),
                                      "type_description_hash": c.type_hash},
                   "message_count": c.count} for c in self._by_id.values()]
        return {"version": 9, "storage_identifier": "mcap",
                "duration": {"nanoseconds": int(duration)},
                "starting_time": {"nanoseconds_since_epoch": int(start)},
                "message_count": self.message_count,
                "topics_with_message_count": topics,
                "compression_format": "", "compression_mode": "",
                "relative_file_paths": [self.path.name],
                "files": [{"path": self.path.name,
                           "starting_time": {"nanoseconds_since_epoch": int(start)},
                           "duration": {"nanoseconds": int(duration)},
                           "message_count": self.message_count}],
                "custom_data": {}, "ros_distro": self.ros_distro}

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        self.flush()
        self._w.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def close(self) -> None:
        """Finish the file: last chunk, rosbag2 metadata, summary, footer; fsync."""
        if self.closed:
            return
        self.flush()
        self._w.add_metadata("rosbag2", {"serialized_metadata": yaml.safe_dump(
            self.rosbag2_metadata(), sort_keys=False)})
        self._w.finish()
        self._fh.flush()
        try:
            os.fsync(self._fh.fileno())
        except OSError:
            pass
        self._fh.close()
        self.closed = True

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
