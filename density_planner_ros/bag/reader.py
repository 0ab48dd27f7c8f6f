"""Read MCAP bags (this package's and rosbag2's), complete or cut short, without ROS.

:class:`BagReader` reads a complete file through its summary and chunk indexes (the
``mcap`` library's seeking reader). A file without a valid footer/summary -- a recorder
killed with SIGKILL, a full disk -- is scanned record by record from the start
(:func:`~density_planner_ros.bag.records.scan`: everything in complete chunks reads back,
a damaged record costs at most that record). The chunks of a complete file are
CRC-checked when it is opened; a file with a corrupt chunk (flipped bytes) is read chunk by
chunk through its chunk index (the summary), and a chunk whose CRC does not match is
skipped (its messages are lost, the others read back) and named in ``info()["problem"]``.

Messages come as :class:`RawMessage` (topic, type, times, CDR bytes) in log-time order;
:meth:`BagReader.decoded` decodes them with ``mcap_ros2``'s decoder from the schema text
stored in the file only, so no installed message packages are needed.
:func:`export_rosbag2_dir` writes the rosbag2 directory layout of a complete file.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import yaml
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Metadata, Statistics

from density_planner_ros.bag import qos as qosmod
from density_planner_ros.bag.records import (MAGIC, BagError, ScanResult, corrupt_chunk, scan,
                                             summary_trusted)
import shutil


@dataclass(frozen=True)
class TopicInfo:
    topic: str
    msgtype: str
    channel_id: int
    message_encoding: str
    schema_encoding: str
    definition: str
    qos: list[dict[str, Any]]
    qos_text: str
    type_hash: str
    message_count: int
    metadata: dict[str, str]

    @property
    def latched(self) -> bool:
        return qosmod.is_latched(self.qos)


@dataclass(frozen=True)
class RawMessage:
    topic: str
    msgtype: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes
    channel_id: int


class BagReader:
    """A ROS 2 MCAP bag. ``complete`` tells whether it has a summary (else it was scanned)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"bag {self.path} does not exist")
        self.scan_result: ScanResult | None = None
        self._statistics: Statistics | None = None
        self._meta: list[Metadata] | None = None
        with open(self.path, "rb") as fh:
            magic = fh.read(len(MAGIC))
            if magic != MAGIC:
                raise BagError(f"{self.path}: not an MCAP file (" + (
                    f"{len(magic)} bytes, shorter than the magic)" if len(magic) < len(MAGIC)
                    else "bad magic)"))
            complete = summary_trusted(fh)
        summary = None
        if complete:
            try:
                with open(self.path, "rb") as fh:
                    r = SeekingReader(fh, validate_crcs=True)
                    summary = r.get_summary()
                    self.header = r.get_header()
                    if summary is not None and corrupt_chunk(fh, summary):
                        summary = None   # scanned below: the valid chunks still read back
            except (McapError, struct.error, ValueError, EOFError) as exc:
                summary = None
                complete = False
                self._summary_problem = str(exc)
        if summary is None or not summary.chunk_indexes and summary.statistics is None:
            complete = False
        self.complete = complete
        if complete:
            self.schemas = dict(summary.schemas)
            self.channels = dict(summary.channels)
            self._statistics = summary.statistics
            self.chunk_count = len(summary.chunk_indexes)
        else:
            self.scan_result = scan(self.path)
            if self.scan_result.header is None:
                raise BagError(f"{self.path}: no MCAP header ({self.scan_result.problem})")
            self.header = self.scan_result.header
            self.schemas = dict(self.scan_result.schemas)
            self.channels = dict(self.scan_result.channels)
            self.chunk_count = self.scan_result.chunks
        self.profile = self.header.profile
        self.library = self.header.library
        self.topics: dict[str, TopicInfo] = {}
        counts = self._channel_counts()
        for cid, ch in sorted(self.channels.items()):
            schema = self.schemas.get(ch.schema_id)
            text = ch.metadata.get("offered_qos_profiles", "")
            try:
                profiles = qosmod.parse_qos(text)
            except (ValueError, yaml.YAMLError):
                profiles = []
            self.topics.setdefault(ch.topic, TopicInfo(
                ch.topic, schema.name if schema else "", cid, ch.message_encoding,
                schema.encoding if schema else "",
                schema.data.decode("utf-8", "replace") if schema else "", profiles, text,
                ch.metadata.get("topic_type_hash", ""), counts.get(cid, 0), dict(ch.metadata)))

    # ------------------------------------------------------------------ summary
    def _channel_counts(self) -> dict[int, int]:
        if self._statistics is not None:
            return dict(self._statistics.channel_message_counts)
        out: dict[int, int] = {}
        for m in self.scan_result.messages if self.scan_result else ():
            out[m.channel_id] = out.get(m.channel_id, 0) + 1
        return out

    @property
    def message_count(self) -> int:
        return sum(t.message_count for t in self.topics.values())

    @property
    def start_time(self) -> int | None:
        if self._statistics is not None:
            return self._statistics.message_start_time if self._statistics.message_count else None
        msgs = self.scan_result.messages if self.scan_result else []
        return min((m.log_time for m in msgs), default=None)

    @property
    def end_time(self) -> int | None:
        if self._statistics is not None:
            return self._statistics.message_end_time if self._statistics.message_count else None
        msgs = self.scan_result.messages if self.scan_result else []
        return max((m.log_time for m in msgs), default=None)

    @property
    def duration_s(self) -> float:
        if self.start_time is None:
            return 0.0
        return (self.end_time - self.start_time) * 1e-9

    def metadata(self) -> dict[str, list[dict[str, str]]]:
        """Metadata records by name (e.g. ``rosbag2``)."""
        if self._meta is None:
            if self.scan_result is not None:
                self._meta = list(self.scan_result.metadata)
            else:
                with open(self.path, "rb") as fh:
                    self._meta = list(SeekingReader(fh).iter_metadata())
        out: dict[str, list[dict[str, str]]] = {}
        for m in self._meta:
            out.setdefault(m.name, []).append(dict(m.metadata))
        return out

    def rosbag2_metadata(self) -> dict[str, Any] | None:
        """The ``serialized_metadata`` of the ``rosbag2`` metadata record, parsed."""
        for rec in self.metadata().get("rosbag2", []):
            text = rec.get("serialized_metadata")
            if text:
                data = yaml.safe_load(text)
                return data.get("rosbag2_bagfile_information", data)
        return None

    # ------------------------------------------------------------------ messages
    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[RawMessage]:
        """Messages in log-time order (file order among equal times); ``end_ns`` exclusive."""
        wanted = set(topics) if topics is not None else None
        types = {cid: (self.schemas[ch.schema_id].name if ch.schema_id in self.schemas else "")
                 for cid, ch in self.channels.items()}

        def keep(channel_id: int, log_time: int) -> bool:
            ch = self.channels.get(channel_id)
            if ch is None or (wanted is not None and ch.topic not in wanted):
                return False
            return (start_ns is None or log_time >= start_ns) and \
                (end_ns is None or log_time < end_ns)

        if self.scan_result is not None:
            msgs = sorted((m for m in self.scan_result.messages if keep(m.channel_id, m.log_time)),
                          key=lambda m: m.log_time)
            for m in msgs:
                yield RawMessage(self.channels[m.channel_id].topic, types[m.channel_id],
                                 m.log_time, m.publish_time, m.sequence, bytes(m.data),
                                 m.channel_id)
            return
        with open(self.path, "rb") as fh:
            reader = SeekingReader(fh)
            for _, ch, m in reader.iter_messages(
                    topics=list(wanted) if wanted is not None else None,
                    start_time=start_ns, end_time=end_ns, log_time_order=True):
                if keep(m.channel_id, m.log_time):
                    yield RawMessage(ch.topic, types[ch.id], m.log_time, m.publish_time,
                                     m.sequence, bytes(m.data), ch.id)

    def decoder(self, channel_id: int) -> Callable[[bytes], Any]:
        """A CDR decoder of a channel built from the schema text in the file (mcap_ros2)."""
        # local: mcap_ros2 (loaded only when messages are decoded)
        from mcap_ros2.decoder import DecoderFactory
        if not hasattr(self, "_factory"):
            self._factory = DecoderFactory()
            self._decoders: dict[int, Callable[[bytes], Any]] = {}
        if channel_id not in self._decoders:
            ch = self.channels[channel_id]
            dec = self._factory.decoder_for(ch.message_encoding, self.schemas.get(ch.schema_id))
            if dec is None:
                raise BagError(f"no decoder for {ch.topic} (encoding {ch.message_encoding!r})")
            self._decoders[channel_id] = dec
        return self._decoders[channel_id]

    def decoded(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                end_ns: int | None = None) -> Iterator[tuple[RawMessage, Any]]:
        """(raw, decoded) pairs; decoded objects have the message's fields as attributes."""
        for raw in self.messages(topics, start_ns, end_ns):
            yield raw, self.decoder(raw.channel_id)(raw.data)

    def info(self) -> dict[str, Any]:
        """A summary like ``ros2 bag info`` (JSON-friendly)."""
        out = {"path": str(self.path), "bytes": self.path.stat().st_size,
               "complete": self.complete, "profile": self.profile, "library": self.library,
               "messages": self.message_count, "chunks": self.chunk_count,
               "start_ns": self.start_time, "duration_s": self.duration_s,
               "topics": {t.topic: {"type": t.msgtype, "count": t.message_count,
                                    "latched": t.latched} for t in self.topics.values()}}
        if self.scan_result is not None:
            out["problem"] = self.scan_result.describe()
            out["dropped_bytes"] = self.scan_result.dropped_bytes
        return out


def rosbag2_metadata_of(reader: BagReader) -> dict[str, Any]:
    """rosbag2 (version 9) metadata of a bag, computed from its channels and messages."""
    start = reader.start_time or 0
    duration = (reader.end_time - start) if reader.end_time is not None else 0
    topics = [{"topic_metadata": {"name": t.topic, "type": t.msgtype,
                                  "serialization_format": t.message_encoding,
                                  "offered_qos_profiles": t.qos,
                                  "type_description_hash": t.type_hash},
               "message_count": t.message_count} for t in reader.topics.values()]
    name = reader.path.name
    distro = (reader.rosbag2_metadata() or {}).get("ros_distro", "jazzy")
    return {"version": 9, "storage_identifier": "mcap",
            "duration": {"nanoseconds": int(duration)},
            "starting_time": {"nanoseconds_since_epoch": int(start)},
            "message_count": reader.message_count, "topics_with_message_count": topics,
            "compression_format": "", "compression_mode": "", "relative_file_paths": [name],
            "files": [{"path": name, "starting_time": {"nanoseconds_since_epoch": int(start)},
                       "duration": {"nanoseconds": int(duration)},
                       "message_count": reader.message_count}],
            "custom_data": {}, "ros_distro": distro}


def export_rosbag2_dir(path: str | Path, out_dir: str | Path, *, link: bool = True) -> Path:
    """Make a rosbag2 bag directory (``metadata.yaml`` + the ``.mcap``) of a complete file,
    as ``ros2 bag record -s mcap`` leaves it, for tools that want the directory layout
    (``rosbags.rosbag2.Reader``, ``ros2 bag play DIR``). Hard-links the file when it can."""
    reader = BagReader(path)
    if not reader.complete:
        raise BagError(f"{path} is not complete; run density-planner bag-repair first")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    target = out / reader.path.name
    if not target.exists():
        try:
            if not link:
                raise OSError
            target.hardlink_to(reader.path)
        except OSError:
            shutil.copyfile(reader.path, target)
    meta = {"rosbag2_bagfile_information": rosbag2_metadata_of(reader)}
    (out / "metadata.yaml").write_text(yaml.safe_dump(meta, sort_keys=False), encoding="utf-8")
    return out
