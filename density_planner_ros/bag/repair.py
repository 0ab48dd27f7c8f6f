"""Rewrite a cut-short or damaged MCAP file (recorder killed, disk full, flipped bytes)
into a complete one.

The records are read with :func:`.records.iter_file_records`: through the chunk index of
the summary when the file has a readable one (a chunk whose record header is damaged is
read with the index's length), else record by record from the start, resynchronising on
the next valid record after a damaged one. A damaged record costs at most its own content
(a chunk whose CRC or decompression fails: its messages); each skipped record is named in
the report, one line each (``skipped``; ``skipped_chunks`` of them chunks), and what was
lost with it (``lost``: a skipped chunk's messages by topic, as its message indexes count
them; messages whose channel or schema record is nowhere in the file). Kept: channels
(with their metadata) and their schemas, messages in file order, metadata records and
attachments
-- every message the project's reader decodes from the damaged file: the schemas and
channels of the whole file (the summary's too, read one by one when its CRC fails) are
gathered in a first pass, so a message of an intact chunk whose channel was defined only
in a lost chunk and in the summary is kept.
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
from mcap_ros2.decoder import DecoderFactory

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
    #: what was lost and why, one line each (a skipped chunk's messages by topic; orphans)
    lost: list[str] = field(default_factory=list)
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
        lines += [f"  lost: {s}" for s in self.lost]
        lines += [f"  read past: {s}" for s in self.recovered]
        return "\n".join(lines)


def schema_problem(message_encoding: str, schema: Schema | None) -> str:
    """Why messages of this encoding cannot be decoded with ``schema`` ("" when they can,
    or when the encoding is not one mcap_ros2 decodes): what the project's reader
    (:meth:`.reader.BagReader.decoder`) would fail on."""
    try:
        DecoderFactory().decoder_for(message_encoding, schema)
    except Exception as exc:  # a damaged schema text: not UTF-8, does not parse
        return f"{type(exc).__name__}: {exc}".splitlines()[0][:200]
    return ""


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
    known = ScanResult()              # first pass: the schemas and channels of the whole file
    for _ in iter_file_records(src, known):
        pass
    res = ScanResult()
    copy = _Copy(src, tmp, compression, chunk_size, known)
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
    res.channels = known.channels           # the lost chunks' topics, wherever defined
    lost = res.lost_lines() + copy.lost_lines()
    orphans = sum(copy.orphans.values())
    if expected is not None and expected > copy.count + orphans:
        lost.append(f"{expected - copy.count - orphans} messages of the statistics' count "
                    "were in the skipped records")
    return RepairReport(str(src), str(out), res.complete, res.describe(), copy.count,
                        len(copy.topics), res.chunks, res.file_bytes, res.dropped_bytes,
                        out.stat().st_size, list(res.skipped), res.skipped_chunks,
                        res.skipped_bytes, list(res.recovered), res.indexed, expected,
                        orphans, lost=lost, end_problem=res.problem)



class _Copy:
    """The records of one file copied into a new file's writer (opened at the header):
    channels and their schemas renumbered, taken from ``known`` (the first pass over the
    whole file), a channel written when its first message comes (the rest at the end); a
    message whose channel or schema record is lost, or whose schema is damaged, dropped
    and counted by channel (undecodable: a reader could not tell its type)."""

    def __init__(self, src: Path, tmp: Path, compression: str, chunk_size: int,
                 known: ScanResult):
        self.src, self.tmp = src, tmp
        self.compression, self.chunk_size = compression, chunk_size
        self.known = known
        self.writer: BagWriter | None = None
        self.schema_map: dict[int, int] = {}
        self.channel_map: dict[int, int] = {}
        self.topics: set[str] = set()
        self.count = 0
        self.orphans: dict[int, int] = {}    # channel id -> messages without a definition
        self.damaged: dict[int, str] = {}    # channel id -> why its schema does not decode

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
        if isinstance(rec, Message):
            cid = self._channel(rec.channel_id)
            if cid is None:
                self.orphans[rec.channel_id] = self.orphans.get(rec.channel_id, 0) + 1
                return
            writer.write(cid, rec.data, rec.log_time, rec.publish_time, rec.sequence)
            self.count += 1
        elif isinstance(rec, Metadata):
            if rec.name != "rosbag2":      # regenerated by the writer on close
                writer.add_metadata(rec.name, rec.metadata)
        elif isinstance(rec, Attachment):
            writer.add_attachment(rec.name, rec.data, rec.media_type, rec.log_time,
                                  rec.create_time)

    def _channel(self, cid: int) -> int | None:
        """The output channel of input channel ``cid`` (added at its first use), None when
        its channel record or its schema is nowhere in the file, or the schema is damaged
        (a summary failing its CRC is read too: its text may not decode)."""
        if cid in self.channel_map:
            return self.channel_map[cid]
        ch: Channel | None = self.known.channels.get(cid)
        schema = self.known.schemas.get(ch.schema_id) if ch is not None and ch.schema_id \
            else None
        if ch is None or (ch.schema_id and schema is None):
            return None
        if cid not in self.damaged:
            self.damaged[cid] = schema_problem(ch.message_encoding, schema)
        if self.damaged[cid]:
            return None
        if schema is not None and schema.id not in self.schema_map:
            self.schema_map[schema.id] = self.writer.add_schema(schema.name, schema.data,
                                                                schema.encoding)
        sid = self.schema_map.get(ch.schema_id, 0)
        self.channel_map[cid] = self.writer.add_channel(
            ch.topic, self.writer.schema_names.get(sid, ""), sid, ch.metadata,
            ch.message_encoding)
        self.topics.add(ch.topic)
        return self.channel_map[cid]

    def finish(self, res: ScanResult) -> None:
        """Write the channels without messages (unless their schema was lost) and close."""
        if self.writer is None:
            raise ValueError(f"{self.src}: no MCAP header ({res.problem or 'empty file'})")
        for cid in sorted(self.known.channels):   # channels without messages keep their place
            self._channel(cid)
        self.writer.close()

    def lost_lines(self) -> list[str]:
        """The messages dropped for want of a definition, and channels not written, why."""
        def why(cid: int) -> str:
            if cid not in self.known.channels:
                return f"channel {cid}: its channel record is lost"
            ch = self.known.channels[cid]
            return f"channel {cid} ({ch.topic}): its schema record is " + (
                f"damaged ({self.damaged[cid]})" if self.damaged.get(cid) else "lost")
        return [f"{n} messages of {why(cid)}" for cid, n in sorted(self.orphans.items())] + [
            f"no messages, not written: {why(cid)}" for cid in sorted(self.damaged)
            if self.damaged[cid] and cid not in self.orphans]
