"""Rewrite a cut-short or damaged MCAP file (recorder killed, disk full, flipped bytes)
into a complete one.

The records are read with :func:`.records.iter_file_records`: through the chunk index of
the summary when the file has a readable one (a chunk whose record header is damaged is
read with the index's length), else record by record from the start, resynchronising on
the next valid record after a damaged one. A damaged record costs at most its own content
(a chunk whose CRC or decompression fails: its messages); each skipped record is named in
the report, one line each (``skipped``; ``skipped_chunks`` of them chunks). Kept: schemas,
channels (with their metadata), messages in file order, metadata records and attachments.
The output is written by :class:`.writer.BagWriter` with the same profile and library
string: chunked, compressed, with message indexes, statistics, summary and a fresh
``rosbag2`` metadata record.
"""
from __future__ import annotations

import os
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema

from density_planner_ros.bag.records import ScanResult, iter_file_records, readable_summary
from density_planner_ros.bag.writer import BagWriter


@dataclass
class RepairReport:
    input: str
    output: str
    was_complete: bool
    problem: str
    messages: int
    topics: int
    chunks_read: int
    input_bytes: int
    dropped_bytes: int
    output_bytes: int
    #: damaged records skipped (their content lost), one line each saying where and why
    skipped: list[str] = field(default_factory=list)
    skipped_chunks: int = 0          # how many of ``skipped`` were chunks
    skipped_bytes: int = 0
    #: damage read past without loss (e.g. a chunk read with its index entry's length)
    recovered: list[str] = field(default_factory=list)
    used_chunk_index: bool = False   # read through the summary's chunk index
    #: messages the file's statistics record announces (None without a readable summary)
    expected_messages: int | None = None
    #: messages of channels whose channel record was lost (undecodable: not written)
    orphan_messages: int = 0
    #: why the read stopped before the footer ("" if it reached it)
    end_problem: str = ""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def text(self) -> str:
        if self.was_complete:
            state = "was already complete"
        elif self.end_problem:
            state = f"was cut short ({self.end_problem})"
        else:
            state = "was damaged"
        of = "" if self.expected_messages is None else f" of {self.expected_messages}"
        how = " (through its chunk index)" if self.used_chunk_index else ""
        lines = [f"{self.input} {state}: recovered {self.messages}{of} messages on "
                 f"{self.topics} topics from {self.chunks_read} chunks{how}, skipped "
                 f"{self.skipped_chunks} damaged chunks and "
                 f"{len(self.skipped) - self.skipped_chunks} other damaged records "
                 f"({self.skipped_bytes} bytes), dropped {self.dropped_bytes} trailing bytes; "
                 f"wrote {self.output} ({self.output_bytes} bytes)"]
        lines += [f"  skipped: {s}" for s in self.skipped]
        lines += [f"  read past: {s}" for s in self.recovered]
        if self.orphan_messages:
            lines.append(f"  dropped {self.orphan_messages} messages whose channel or schema "
                         "record was lost")
        return "\n".join(lines)


def repair(src: str | Path, dst: str | Path | None = None, *, compression: str = "zstd",
           chunk_size: int = 1 << 20) -> RepairReport:
    """Rewrite ``src`` into a complete file ``dst`` (default: ``src`` itself, atomically)."""
    src = Path(src)
    if not src.is_file():
        raise FileNotFoundError(f"bag {src} does not exist")
    out = Path(dst) if dst else src
    if out.is_dir():
        raise ValueError(f"output {out} is a directory, not a file")
    summary = readable_summary(src)
    expected = summary.statistics.message_count \
        if summary is not None and summary.statistics is not None else None
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    res = ScanResult()
    writer: BagWriter | None = None
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}
    pending_channels: dict[int, Channel] = {}
    topics: set[str] = set()
    count = orphans = 0
    try:
        for rec in iter_file_records(src, res):
            if isinstance(rec, Header):
                if writer is None:
                    writer = BagWriter(tmp, compression=compression, chunk_size=chunk_size,
                                       overwrite=True, profile=rec.profile,
                                       library=rec.library or None, flush_interval=1e9)
                continue
            if writer is None:
                raise ValueError(f"{src}: the first record is not an MCAP header")
            if isinstance(rec, Schema):
                if rec.id not in schema_map:
                    schema_map[rec.id] = writer.add_schema(rec.name, rec.data, rec.encoding)
            elif isinstance(rec, Channel):
                if rec.id not in channel_map and rec.id not in pending_channels:
                    pending_channels[rec.id] = rec
            elif isinstance(rec, Message):
                cid = channel_map.get(rec.channel_id)
                if cid is None:
                    ch = pending_channels.get(rec.channel_id)
                    if ch is None or (ch.schema_id and ch.schema_id not in schema_map):
                        # a message of a channel whose record, or whose schema, was lost
                        # (undecodable: a reader could not tell its type)
                        orphans += 1
                        continue
                    del pending_channels[rec.channel_id]
                    sid = schema_map.get(ch.schema_id, 0)
                    cid = writer.add_channel(ch.topic, writer.schema_names.get(sid, ""), sid,
                                             ch.metadata, ch.message_encoding)
                    channel_map[ch.id] = cid
                    topics.add(ch.topic)
                writer.write(cid, rec.data, rec.log_time, rec.publish_time, rec.sequence)
                count += 1
            elif isinstance(rec, Metadata):
                if rec.name != "rosbag2":      # regenerated by the writer on close
                    writer.add_metadata(rec.name, rec.metadata)
            elif isinstance(rec, Attachment):
                writer.add_attachment(rec.name, rec.data, rec.media_type, rec.log_time,
                                      rec.create_time)
        if writer is None:
            raise ValueError(f"{src}: no MCAP header ({res.problem or 'empty file'})")
        for ch in pending_channels.values():   # channels without messages keep their place
            if ch.schema_id and ch.schema_id not in schema_map:
                continue                       # (unless their schema was lost)
            sid = schema_map.get(ch.schema_id, 0)
            channel_map[ch.id] = writer.add_channel(
                ch.topic, writer.schema_names.get(sid, ""), sid, ch.metadata, ch.message_encoding)
            topics.add(ch.topic)
        writer.close()
        os.replace(tmp, out)
    except BaseException:
        if writer is not None and not writer.closed:
            try:
                writer._fh.close()
            except OSError:
                pass
        tmp.unlink(missing_ok=True)
        raise
    return RepairReport(str(src), str(out), res.complete, res.describe(), count, len(topics),
                        res.chunks, res.file_bytes, res.dropped_bytes, out.stat().st_size,
                        list(res.skipped), res.skipped_chunks, res.skipped_bytes,
                        list(res.recovered), res.indexed, expected, orphans, res.problem)
