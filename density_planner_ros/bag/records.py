"""Record scanning of MCAP files, complete or cut short or damaged, without ROS (the
layer below :class:`~density_planner_ros.bag.reader.BagReader`, as the ``mcap`` library's
``stream_reader`` is below its ``reader``).

A file without a valid footer/summary -- a recorder killed with SIGKILL, a full disk -- is
scanned record by record from the start up to the last complete, CRC-valid record
(:func:`iter_records`, :func:`scan`): everything in complete chunks reads back. A file with
a readable summary is read through its chunk index (:func:`iter_indexed_records`): a chunk
whose own length field or opcode is damaged is read with the index's length, its CRC
proving the content, and a chunk whose CRC does not match is skipped (its messages are
lost, the others read back).

A damaged record in the middle of a file (a flipped length or opcode byte) costs at most
that record: without a readable summary the scan resynchronises on the next valid record
(a known opcode and a length that fits, followed by a chain of records reaching a chunk
whose CRC and decompression check out, the data end, or 8 well-framed records) and reads on
from there. Every skipped record is named (one line each) in :attr:`ScanResult.skipped`.
"""
from __future__ import annotations

import io
import mmap
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import (Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd,
                          Footer, Header, Message, MessageIndex, Metadata, MetadataIndex,
                          Schema, Statistics, SummaryOffset)
from mcap.stream_reader import breakup_chunk

from density_planner_ros.bag.framing import (MAGIC, chunk_fields_end, natural_end,
                                             next_valid_record, opname, parse_record,
                                             plausible_at, summary_fails_crc,
                                             summary_trusted)


class BagError(ValueError):
    """The file is not a readable MCAP file (bad input: a ValueError)."""


@dataclass
class ScanResult:
    """What a record-by-record scan of a (possibly truncated) file found."""

    header: Header | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    metadata: list[Metadata] = field(default_factory=list)
    attachments: list[Attachment] = field(default_factory=list)
    chunks: int = 0
    data_end: bool = False
    footer: bool = False
    good_bytes: int = 0          # file prefix made of complete, valid records
    file_bytes: int = 0
    problem: str = ""            # why the scan stopped early ("" if it reached the footer)
    #: damaged records skipped on the way (their content is lost), one line each
    skipped: list[str] = field(default_factory=list)
    skipped_chunks: int = 0      # how many of ``skipped`` were chunks (messages lost)
    skipped_bytes: int = 0       # bytes of the skipped records (not counting the tail)
    #: damage read past without loss (a chunk read through its index entry), one line each
    recovered: list[str] = field(default_factory=list)
    indexed: bool = False        # read through the summary's chunk index
    #: the messages of each skipped chunk (by its byte offset) per channel id, as the
    #: message indexes that follow it count them (a scan reads those after the chunk)
    lost: dict[int, dict[int, int]] = field(default_factory=dict)
    lost_chunk: int | None = None    # the skipped chunk whose message indexes come next

    @property
    def complete(self) -> bool:
        return self.footer and not self.problem and not self.skipped and not self.recovered

    def describe(self) -> str:
        """Everything wrong with the file, one line ("" for a complete, valid file)."""
        return "; ".join(self.skipped + self.lost_lines() + self.recovered +
                         ([self.problem] if self.problem else []))

    def lost_lines(self) -> list[str]:
        """What each skipped chunk held, one line each (topic: messages)."""
        def topic(cid: int) -> str:
            ch = self.channels.get(cid)
            return ch.topic if ch is not None else f"channel {cid}"
        return [f"the chunk at byte {at} held {sum(by.values())} messages per its message "
                f"indexes (" + ", ".join(f"{topic(c)}: {n}" for c, n in sorted(by.items())) + ")"
                for at, by in sorted(self.lost.items())]

    @property
    def dropped_bytes(self) -> int:
        return self.file_bytes - self.good_bytes


def _collect(res: ScanResult, r: Any, keep_messages: bool) -> None:
    """Note a record in ``res`` (schemas, channels, metadata, messages...)."""
    if isinstance(r, Header):
        res.header = r
    elif isinstance(r, Schema):
        res.schemas.setdefault(r.id, r)
    elif isinstance(r, Channel):
        res.channels.setdefault(r.id, r)
    elif isinstance(r, Message):
        if keep_messages:
            res.messages.append(r)
    elif isinstance(r, MessageIndex):
        if res.lost_chunk is not None:       # an index of the chunk just skipped
            lost = res.lost.setdefault(res.lost_chunk, {})
            lost[r.channel_id] = lost.get(r.channel_id, 0) + len(r.records)
        return
    elif isinstance(r, Metadata):
        res.metadata.append(r)
    elif isinstance(r, Attachment):
        res.attachments.append(r)
    elif isinstance(r, DataEnd):
        res.data_end = True
    res.lost_chunk = None


#: Records of the summary section and the file's ends: in a data section they are damage.
_NOT_IN_DATA = (Header, Footer, ChunkIndex, AttachmentIndex, Statistics, MetadataIndex,
                SummaryOffset)


def _unexpected(record: Any, pos: int, end: int, size: int, res: ScanResult) -> bool:
    """Whether a record that parsed cannot be where it is, in the data section: a summary
    record, a second header, a footer not at the end of the file, or a message outside the
    chunks of a chunked file (what a flipped opcode makes of a message index, say)."""
    if isinstance(record, Footer):
        return end + len(MAGIC) != size
    if isinstance(record, Header):
        return pos != len(MAGIC)
    if isinstance(record, _NOT_IN_DATA):
        return True
    return isinstance(record, Message) and res.chunks > 0


def iter_records(path: str | Path, result: ScanResult | None = None,
                 validate_crcs: bool = True, keep_messages: bool = False,
                 resync: bool = True) -> Iterator[Any]:
    """Yield the records of a file in order (chunks opened), record by record from the
    start. A damaged record (an impossible length, a record that does not parse, a chunk
    whose CRC or decompression fails) is skipped: the scan reads on at its end when the
    framing there holds, else at the next valid record (:func:`.framing.next_valid_record`),
    each skip named in ``result.skipped``. It stops cleanly at an incomplete record with
    nothing valid after it (a cut-short file: ``result.problem``). ``result`` (if given)
    collects what was found (messages too with ``keep_messages``); ``resync=False`` stops
    at the first damage."""
    res = result if result is not None else ScanResult()
    with open(path, "rb") as fh:
        size = fh.seek(0, io.SEEK_END)
        res.file_bytes = size
        if size < len(MAGIC):
            res.problem = "file shorter than the MCAP magic"
            return
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            if mm[:len(MAGIC)] != MAGIC:
                raise BagError(f"{path}: not an MCAP file (bad magic)")
            yield from _Scan(mm, size, res, validate_crcs, keep_messages, resync).records()


class _Scan:
    """One record-by-record scan of a mapped file (:func:`iter_records`): the position of
    the record being read, and what was found so far (``res``)."""

    def __init__(self, mm: Any, size: int, res: ScanResult, validate_crcs: bool,
                 keep_messages: bool, resync: bool):
        self.mm, self.size, self.res = mm, size, res
        self.validate_crcs, self.keep_messages = validate_crcs, keep_messages
        self.resync = resync
        self.pos = len(MAGIC)
        res.good_bytes = self.pos

    def records(self) -> Iterator[Any]:
        """The records from :attr:`pos` on, to the footer or the first damage nothing valid
        follows."""
        mm, size, res = self.mm, self.size, self.res
        while True:
            pos = self.pos
            if pos + 9 > size:
                res.problem = "truncated record header" if pos < size else \
                    "file ends without footer"
                return
            opcode, length = struct.unpack_from("<BQ", mm, pos)
            record, end, bad, why, note = self._frame(pos, opcode, length)
            inner = None
            if not bad and isinstance(record, Chunk):
                try:
                    inner = breakup_chunk(record, validate_crc=self.validate_crcs)
                except Exception as exc:   # read on at its end if the framing holds
                    bad = f"corrupt chunk at byte {pos} skipped ({type(exc).__name__}: {exc})"
                    nxt = self.skip(bad, opcode, end if plausible_at(mm, end, size) else None)
                    if nxt is None:
                        res.problem = bad
                        return
                    self.pos = nxt
                    continue
            if bad:
                nxt = self.skip(why, opcode, None)
                if nxt is None:
                    res.problem = bad
                    return
                self.pos = nxt
                continue
            if note:
                res.recovered.append(note)
            records = inner if inner is not None else [record]
            if inner is not None:
                res.chunks += 1
            for r in records:
                _collect(res, r, self.keep_messages)
                if r is not None:
                    yield r
            self.pos = pos = end
            res.good_bytes = pos
            if isinstance(record, Footer):
                res.footer = True
                if mm[pos:pos + len(MAGIC)] != MAGIC:
                    res.problem = "missing closing magic after the footer"
                else:
                    res.good_bytes = pos + len(MAGIC)
                return

    def _frame(self, pos: int, opcode: int, length: int) -> tuple[Any, int, str, str, str]:
        """The record at ``pos`` (its header: ``opcode``, ``length``) and where it ends:
        (record, end, bad, why, note) -- ``bad``: why the scan stops here, ``why``: why the
        record is skipped (both "" for a good record), ``note``: damage read past without
        loss."""
        mm, size, res = self.mm, self.size, self.res
        end = pos + 9 + length
        bad = why = ""        # why the scan stops here / why the record is skipped
        record = None
        if end > size:
            bad = (f"truncated {opname(opcode)} record at byte {pos} "
                   f"({size - pos} of {9 + length} bytes present)")
            why = (f"{opname(opcode)} record at byte {pos} skipped (its length "
                   f"{length} reaches beyond the end of the file)")
        else:
            try:
                record = parse_record(mm[pos:end])
            except Exception as exc:
                bad = f"corrupt record at byte {pos}: {type(exc).__name__}: {exc}"
                why = (f"{opname(opcode)} record at byte {pos} skipped (it does not "
                       f"parse: {type(exc).__name__}: {exc})")
        if not bad and not res.data_end and _unexpected(record, pos, end, size, res):
            bad = (f"unexpected {opname(opcode)} record at byte {pos} in the data "
                   "section")
            why = (f"{opname(opcode)} record at byte {pos} skipped (unexpected in "
                   "the data section: a damaged opcode?)")
        note = ""             # damage read past without loss
        if (opcode == Opcode.CHUNK and (bad or not plausible_at(mm, end, size))) or \
                (bad and opcode != Opcode.CHUNK and not res.data_end):
            found = self._chunk_by_fields(pos, opcode, length, end)
            if found is not None:
                record, end, note = found
                bad = why = ""
        natural = None if bad or note or isinstance(record, Footer) or \
            plausible_at(mm, end, size) else natural_end(record, pos)
        if natural is not None and natural < end:
            # no record follows and the fields end before the length says: the
            # length field grew (the excess parsed as padding)
            if plausible_at(mm, natural, size):
                note = (f"{opname(opcode)} record at byte {pos} has a damaged length "
                        f"({length} bytes; its fields take {natural - pos - 9}): read "
                        f"on at byte {natural}")
                end = natural
            else:
                bad = (f"{opname(opcode)} record at byte {pos} has a damaged length "
                       f"({length} bytes: no record follows it)")
                why = (f"{opname(opcode)} record at byte {pos} skipped (its length "
                       f"{length} is damaged: no record follows it)")
        return record, end, bad, why, note

    def _chunk_by_fields(self, pos: int, opcode: int, length: int, end: int
                         ) -> tuple[Chunk, int, str] | None:
        """The chunk at ``pos`` read past a damaged length or opcode by its own fields
        (:func:`chunk_fields_end`): (chunk, its end, the note naming the damage), or None
        where they do not frame one. Its CRC and decompression prove the content: checked
        by the caller for a chunk opcode, here, with a CRC present, for another one."""
        mm, size = self.mm, self.size
        nat = chunk_fields_end(mm, pos, size)
        if nat is None or (nat == end and opcode == Opcode.CHUNK) or \
                not plausible_at(mm, nat, size):
            return None
        try:
            chunk = parse_record(bytes([Opcode.CHUNK]) + struct.pack(
                "<Q", nat - pos - 9) + mm[pos + 9:nat])
            if opcode != Opcode.CHUNK:
                if not chunk.uncompressed_crc:
                    raise BagError("no CRC to prove it")
                breakup_chunk(chunk, validate_crc=True)
        except Exception:
            return None
        what = "length" if opcode == Opcode.CHUNK else f"opcode ({opcode:#04x})"
        return chunk, nat, (f"CHUNK record at byte {pos} has a damaged {what} "
                            f"({length} bytes; its fields take {nat - pos - 9}): read "
                            f"on at byte {nat}")

    def skip(self, bad: str, opcode: int, at_end: int | None) -> int | None:
        """Where to read on after the damaged record at :attr:`pos` (None: stop): at
        ``at_end`` if given, else at the next valid record
        (:func:`.framing.next_valid_record`)."""
        pos, res = self.pos, self.res
        if at_end is None:
            q = next_valid_record(self.mm, pos + 1, self.size, self.validate_crcs) \
                if self.resync and not res.data_end else None
            if q is None:
                return None
            res.skipped.append(f"{bad}; read on at the next valid record, byte {q} "
                               f"({q - pos} bytes skipped)")
        else:
            q = at_end
            res.skipped.append(bad)
        res.skipped_bytes += q - pos
        if opcode == Opcode.CHUNK:
            res.skipped_chunks += 1
            res.lost_chunk = pos
        return q


def readable_summary(path: str | Path) -> Any:
    """The summary of a file with a valid footer, a summary whose CRC holds and a chunk
    index, else None."""
    try:
        with open(path, "rb") as fh:
            if not summary_trusted(fh):
                return None
            fh.seek(0)
            summary = SeekingReader(fh, validate_crcs=True).get_summary()
    except Exception:
        return None
    return summary if summary is not None and summary.chunk_indexes else None


def iter_indexed_records(path: str | Path, summary: Any, result: ScanResult | None = None,
                         validate_crcs: bool = True, keep_messages: bool = False
                         ) -> Iterator[Any]:
    """Yield the records of a file through its summary (``readable_summary``): the header,
    the summary's schemas and channels, every chunk of the chunk index in file order
    (opened), then the metadata and attachments of their indexes. A chunk that does not
    parse at its indexed place is read with the index's length (a damaged opcode or length
    field; the CRC proves the content); one that still fails, or whose CRC or decompression
    fails, is skipped and named in ``result.skipped``."""
    res = result if result is not None else ScanResult()
    res.indexed = True
    with open(path, "rb") as fh:
        size = fh.seek(0, io.SEEK_END)
        res.file_bytes = size
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            if mm[:len(MAGIC)] != MAGIC:
                raise BagError(f"{path}: not an MCAP file (bad magic)")
            header = _indexed_header(mm, size, res)
            _collect(res, header, keep_messages)
            yield header
            for r in list(summary.schemas.values()) + list(summary.channels.values()):
                _collect(res, r, keep_messages)
                yield r
            for idx in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
                inner = _indexed_chunk(mm, idx, size, res, validate_crcs)
                if inner is None:
                    continue
                _check_message_indexes(mm, idx, res)
                for r in inner:
                    _collect(res, r, keep_messages)
                    yield r
            for kind, entries in (("metadata", summary.metadata_indexes),
                                  ("attachment", summary.attachment_indexes)):
                for e in entries:
                    want = Metadata if kind == "metadata" else Attachment
                    try:
                        record = parse_record(mm[e.offset:e.offset + e.length])
                        if not isinstance(record, want):
                            raise BagError(f"a {type(record).__name__} record")
                    except Exception as exc:
                        res.skipped.append(f"corrupt {kind} record at byte {e.offset} skipped "
                                           f"({type(exc).__name__}: {exc})")
                        res.skipped_bytes += e.length
                        continue
                    _collect(res, record, keep_messages)
                    yield record
            res.data_end = res.footer = True
            res.good_bytes = size


def _indexed_header(mm: Any, size: int, res: ScanResult) -> Header:
    """The header record after the magic; a damaged one is named in ``res.recovered`` and
    stands in as an empty header (profile and library unknown)."""
    header = None
    if size >= len(MAGIC) + 9:
        _, hlen = struct.unpack_from("<BQ", mm, len(MAGIC))
        try:
            header = parse_record(mm[len(MAGIC):len(MAGIC) + 9 + hlen])
        except Exception:
            header = None
    if not isinstance(header, Header):
        res.recovered.append(f"damaged header record at byte {len(MAGIC)}: profile "
                             "and library unknown")
        header = Header(profile="", library="")
    return header


def _indexed_chunk(mm: Any, idx: Any, size: int, res: ScanResult, validate_crcs: bool
                   ) -> list[Any] | None:
    """The records of the chunk a chunk index entry points at, or None where it is
    skipped (outside the file, not parsing even with the index's length, a failing CRC or
    decompression: named in ``res.skipped``)."""
    start, n = idx.chunk_start_offset, idx.chunk_length
    if start < len(MAGIC) or n < 9 or start + n > size:
        res.skipped.append(f"chunk index entry for byte {start} ({n} bytes) "
                           "points outside the file: skipped")
        res.skipped_chunks += 1
        return None
    blob = mm[start:start + n]
    opcode, length = struct.unpack_from("<BQ", blob, 0)
    try:
        if opcode != Opcode.CHUNK or length != n - 9:
            raise BagError(f"record header opcode {opcode:#04x}, length {length}")
        record = parse_record(blob)
        if not isinstance(record, Chunk):
            raise BagError(f"a {type(record).__name__} record, not a chunk")
        fixed = ""
    except Exception as exc:
        first = f"{type(exc).__name__}: {exc}"
        try:
            record = parse_record(bytes([Opcode.CHUNK]) +
                                   struct.pack("<Q", n - 9) + blob[9:])
            fixed = (f"chunk at byte {start} has a damaged record header (opcode "
                     f"{opcode:#04x}, length {length}; the chunk index says "
                     f"{n - 9}): read with the index's length")
        except Exception:
            record, fixed = None, first
    try:
        if record is None:
            raise BagError(fixed)
        inner = breakup_chunk(record, validate_crc=validate_crcs)
    except Exception as exc:
        why = str(exc) if record is None else f"{type(exc).__name__}: {exc}"
        res.skipped.append(f"corrupt chunk at byte {start} skipped ({why})")
        res.skipped_chunks += 1
        res.skipped_bytes += n
        return None
    if fixed:
        res.recovered.append(fixed)
    res.chunks += 1
    return inner


def _check_message_indexes(mm: Any, idx: Any, res: ScanResult) -> None:
    """Name the damaged message indexes of a chunk in ``res.recovered`` (they are not
    needed to read it: the chunk holds the messages; bag-repair writes new ones)."""
    start, n = idx.chunk_start_offset, idx.chunk_length
    region_end = start + n + idx.message_index_length
    for cid, off in sorted(idx.message_index_offsets.items(), key=lambda x: x[1]):
        mi = None
        if start + n <= off and off + 9 <= region_end:
            op, ln = struct.unpack_from("<BQ", mm, off)
            if op == Opcode.MESSAGE_INDEX and off + 9 + ln <= region_end:
                try:
                    mi = parse_record(mm[off:off + 9 + ln])
                except Exception:
                    mi = None
        if not isinstance(mi, MessageIndex) or mi.channel_id != cid or \
                natural_end(mi, off) != off + 9 + ln:
            res.recovered.append(f"MESSAGE_INDEX record at byte {off} (channel "
                                 f"{cid}) is damaged; its chunk at byte {start} "
                                 "holds the messages")


def iter_file_records(path: str | Path, result: ScanResult | None = None,
                      validate_crcs: bool = True, keep_messages: bool = False) -> Iterator[Any]:
    """The records of any file: through its chunk index when it has a readable summary
    (:func:`iter_indexed_records`), else by a resynchronising scan (:func:`iter_records`)."""
    summary = readable_summary(path)
    if summary is not None:
        return iter_indexed_records(path, summary, result, validate_crcs, keep_messages)
    res = result if result is not None else ScanResult()
    with open(path, "rb") as fh:
        if summary_fails_crc(fh):
            res.recovered.append("the summary section fails the footer's CRC: not used as "
                                 "the chunk index, its records read one by one")
    return iter_records(path, res, validate_crcs, keep_messages)


def scan(path: str | Path, validate_crcs: bool = True) -> ScanResult:
    """Read a whole file record by record (see :func:`iter_file_records`), keeping every
    message."""
    res = ScanResult()
    for _ in iter_file_records(path, res, validate_crcs, keep_messages=True):
        pass
    return res


def corrupt_chunk(fh, summary) -> bool:
    """Whether any chunk of a complete file fails its CRC (or does not parse)."""
    for idx in summary.chunk_indexes:
        fh.seek(idx.chunk_start_offset)
        blob = fh.read(idx.chunk_length)
        try:
            record = parse_record(blob)
            if not isinstance(record, Chunk):
                return True
            breakup_chunk(record, validate_crc=True)
        except Exception:
            return True
    return False
