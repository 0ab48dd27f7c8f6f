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
    copy = _Copy(src, tmp, compression, chunk_size)
    try:
        for rec in iter_file_records(src, res):
            copy.add(rec)
        copy.finish(res)
        os.replace(tmp, out)
    except BaseException:
        if copy.writer is not None and not copy.writer.closed:
            try:
                copy.writer._fh.close()
            except OSError:
                pass
        tmp.unlink(missing_ok=True)
        raise
    return RepairReport(str(src), str(out), res.complete, res.describe(), copy.count,
                        len(copy.topics), res.chunks, res.file_bytes, res.dropped_bytes,
                        out.stat().st_size, list(res.skipped), res.skipped_chunks,
                        res.skipped_bytes, list(res.recovered), res.indexed, expected,
                        copy.orphans, res.problem)


class _Copy:
    """The records of one file copied into a new file's writer (opened at the header):
    schemas and channels renumbered, a channel written when its first message comes (the
    rest at the end), a message whose channel or schema record was lost dropped and
    counted (undecodable: a reader could not tell its type)."""

    def __init__(self, src: Path, tmp: Path, compression: str, chunk_size: int):
        self.src, self.tmp = src, tmp
        self.compression, self.chunk_size = compression, chunk_size
        self.writer: BagWriter | None = None
        self.schema_map: dict[int, int] = {}
        self.channel_map: dict[int, int] = {}
        self.pending_channels: dict[int, Channel] = {}
        self.topics: set[str] = set()
        self.count = self.orphans = 0

    def add(self, rec: Any) -> None:
        """Copy one record."""
        if isinstance(rec, Header):
            if self.writer is None:
                self.writer = BagWriter(self.tmp, compression=self.compression,
                                        chunk_size=self.chunk_size, overwrite=True,
                                        profile=rec.profile, library=rec.library or None,
                                        flush_interval=1e9)
            return
        writer = self.writer
        if writer is None:
            raise ValueError(f"{self.src}: the first record is not an MCAP header")
        if isinstance(rec, Schema):
            if rec.id not in self.schema_map:
                self.schema_map[rec.id] = writer.add_schema(rec.name, rec.data, rec.encoding)
        elif isinstance(rec, Channel):
            if rec.id not in self.channel_map and rec.id not in self.pending_channels:
                self.pending_channels[rec.id] = rec
        elif isinstance(rec, Message):
            cid = self.channel_map.get(rec.channel_id)
            if cid is None:
                ch = self.pending_channels.get(rec.channel_id)
                if ch is None or (ch.schema_id and ch.schema_id not in self.schema_map):
                    # a message of a channel whose record, or whose schema, was lost
                    # (undecodable: a reader could not tell its type)
                    self.orphans += 1
                    return
                del self.pending_channels[rec.channel_id]
                cid = self._add_channel(ch)
            writer.write(cid, rec.data, rec.log_time, rec.publish_time, rec.sequence)
            self.count += 1
        elif isinstance(rec, Metadata):
            if rec.name != "rosbag2":      # regenerated by the writer on close
                writer.add_metadata(rec.name, rec.metadata)
        elif isinstance(rec, Attachment):
            writer.add_attachment(rec.name, rec.data, rec.media_type, rec.log_time,
                                  rec.create_time)

    def _add_channel(self, ch: Channel) -> int:
        sid = self.schema_map.get(ch.schema_id, 0)
        cid = self.writer.add_channel(ch.topic, self.writer.schema_names.get(sid, ""), sid,
                                      ch.metadata, ch.message_encoding)
        self.channel_map[ch.id] = cid
        self.topics.add(ch.topic)
        return cid

    def finish(self, res: ScanResult) -> None:
        """Write the channels without messages (unless their schema was lost) and close."""
        if self.writer is None:
            raise ValueError(f"{self.src}: no MCAP header ({res.problem or 'empty file'})")
        for ch in self.pending_channels.values():   # channels without messages keep their place
            if ch.schema_id and ch.schema_id not in self.schema_map:
                continue                            # (unless their schema was lost)
            self._add_channel(ch)
        self.writer.close()
