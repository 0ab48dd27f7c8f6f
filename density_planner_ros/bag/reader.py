"""Read MCAP bags (this package's and rosbag2's), complete or cut short, without ROS.

:class:`BagReader` reads a complete file through its summary and chunk indexes (the
``mcap`` library's seeking reader). A file without a valid footer/summary -- a recorder
killed with SIGKILL, a full disk -- is scanned record by record from the start up to the
last complete, CRC-valid record (:func:`scan`): everything in complete chunks reads back.
The chunks of a complete file are CRC-checked when it is opened; a file with a corrupt
chunk (flipped bytes) is read chunk by chunk through its chunk index (the summary), and a
chunk whose CRC does not match is skipped (its messages are lost, the others read back)
and named in ``info()["problem"]``.

A damaged record in the middle of a file (a flipped length or opcode byte) costs at most
that record: a file with a readable summary is read through its chunk index (a chunk
whose own length field is damaged is read with the index's length, its CRC proving the
content); without one the scan resynchronises on the next valid record (a known opcode and
a length that fits, followed by a chain of records reaching a chunk whose CRC and
decompression check out, the data end, or 8 well-framed records) and reads on from there.
Every skipped record is named (one line each) in :attr:`ScanResult.skipped`.

Messages come as :class:`RawMessage` (topic, type, times, CDR bytes) in log-time order;
:meth:`BagReader.decoded` decodes them with ``mcap_ros2``'s decoder from the schema text
stored in the file only, so no installed message packages are needed.
"""
from __future__ import annotations

import io
import mmap
import re
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import yaml
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import (Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd,
                          Footer, Header, Message, MessageIndex, Metadata, MetadataIndex,
                          Schema, Statistics, SummaryOffset)
from mcap.stream_reader import StreamReader, breakup_chunk

from density_planner_ros.bag import qos as qosmod

MAGIC = b"\x89MCAP0\r\n"
_FOOTER_LEN = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc


class BagError(ValueError):
    """The file is not a readable MCAP file (bad input: a ValueError)."""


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

    @property
    def complete(self) -> bool:
        return self.footer and not self.problem and not self.skipped and not self.recovered

    def describe(self) -> str:
        """Everything wrong with the file, one line ("" for a complete, valid file)."""
        return "; ".join(self.skipped + self.recovered + ([self.problem] if self.problem else []))

    @property
    def dropped_bytes(self) -> int:
        return self.file_bytes - self.good_bytes


def _parse_record(blob: bytes) -> Any:
    """One MCAP record (opcode + length + body) parsed by the mcap library."""
    return next(iter(StreamReader(io.BytesIO(blob), skip_magic=True, emit_chunks=True).records))


def _opname(opcode: int) -> str:
    try:
        return Opcode(opcode).name
    except ValueError:
        return hex(opcode)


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
    elif isinstance(r, Metadata):
        res.metadata.append(r)
    elif isinstance(r, Attachment):
        res.attachments.append(r)
    elif isinstance(r, DataEnd):
        res.data_end = True


#: Record types a data section holds at its top level: where a scan may resynchronise.
_DATA_OPCODES = frozenset({Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE, Opcode.CHUNK,
                           Opcode.MESSAGE_INDEX, Opcode.ATTACHMENT, Opcode.METADATA,
                           Opcode.DATA_END})
_KNOWN_OPCODES = frozenset(int(o) for o in Opcode)
#: A candidate record start: a data-section opcode and a length below 2^48 (cheap prefilter).
_CANDIDATE = re.compile(b"[" + b"".join(re.escape(bytes([o])) for o in sorted(_DATA_OPCODES))
                        + b"](?s:.{6})\x00\x00")
#: Consecutive well-framed records that prove a resynchronisation point in a file without
#: chunks (a chained chunk with a valid CRC, or the data end, proves it at once).
_RESYNC_CHAIN = 8


def _str_len(s: str) -> int:
    return 4 + len(s.encode("utf-8"))


def _map_len(m: dict) -> int:
    return 4 + sum(_str_len(k) + _str_len(v) for k, v in m.items())


def _natural_end(record: Any, pos: int) -> int | None:
    """Where a parsed record's fields end (a record whose length field was damaged upwards
    parses, the excess read as padding), or None where that is not computed."""
    if isinstance(record, Chunk):
        n = 8 + 8 + 8 + 4 + _str_len(record.compression) + 8 + len(record.data)
    elif isinstance(record, MessageIndex):
        n = 2 + 4 + 16 * len(record.records)
    elif isinstance(record, Schema):
        n = 2 + _str_len(record.name) + _str_len(record.encoding) + 4 + len(record.data)
    elif isinstance(record, Channel):
        n = 2 + 2 + _str_len(record.topic) + _str_len(record.message_encoding) + \
            _map_len(record.metadata)
    elif isinstance(record, DataEnd):
        n = 4
    else:
        return None
    return pos + 9 + n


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


def _chunk_fields_end(mm: Any, pos: int, size: int) -> int | None:
    """Where the chunk record at ``pos`` ends by its own fields (compression name and
    records lengths), whatever its length field says; None if that is not in the file."""
    at = pos + 9 + 8 + 8 + 8 + 4
    if at + 4 > size:
        return None
    (clen,) = struct.unpack_from("<I", mm, at)
    if clen > 64:
        return None
    at += 4 + clen
    if at + 8 > size:
        return None
    (rlen,) = struct.unpack_from("<Q", mm, at)
    end = at + 8 + rlen
    return end if end <= size else None


def _plausible_at(mm: Any, q: int, size: int) -> bool:
    """Whether a record (or the end of a cut-short file) can begin at ``q``: a known opcode
    and a length that fits the file, or that a cut file ends inside of (below 2^40)."""
    if q + 9 > size:
        return q <= size          # end of file, or a cut inside the next record header
    opcode, length = struct.unpack_from("<BQ", mm, q)
    return opcode in _KNOWN_OPCODES and (q + 9 + length <= size or length < 1 << 40)


def _chain_ok(mm: Any, q: int, size: int, validate_crcs: bool) -> bool:
    """Whether well-framed data-section records start at ``q`` and chain on to a chunk
    whose CRC and decompression check out, to the data end, or for :data:`_RESYNC_CHAIN`
    records."""
    for _ in range(_RESYNC_CHAIN):
        if q + 9 > size:
            return False
        opcode, length = struct.unpack_from("<BQ", mm, q)
        end = q + 9 + length
        if opcode not in _DATA_OPCODES or end > size:
            return False
        try:
            rec = _parse_record(mm[q:end])
            if isinstance(rec, Chunk):
                breakup_chunk(rec, validate_crc=validate_crcs)
                return True
        except Exception:
            return False
        if isinstance(rec, DataEnd):
            return True
        q = end
    return True


def _resync(mm: Any, start: int, size: int, validate_crcs: bool) -> int | None:
    """The first position from ``start`` on where valid records begin again (see
    :func:`_chain_ok`), or None."""
    q = start
    while True:
        m = _CANDIDATE.search(mm, q)
        if m is None:
            return None
        q = m.start()
        if _chain_ok(mm, q, size, validate_crcs):
            return q
        q += 1


def iter_records(path: str | Path, result: ScanResult | None = None,
                 validate_crcs: bool = True, keep_messages: bool = False,
                 resync: bool = True) -> Iterator[Any]:
    """Yield the records of a file in order (chunks opened), record by record from the
    start. A damaged record (an impossible length, a record that does not parse, a chunk
    whose CRC or decompression fails) is skipped: the scan reads on at its end when the
    framing there holds, else at the next valid record (:func:`_resync`), each skip named in
    ``result.skipped``. It stops cleanly at an incomplete record with nothing valid after it
    (a cut-short file: ``result.problem``). ``result`` (if given) collects what was found
    (messages too with ``keep_messages``); ``resync=False`` stops at the first damage."""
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
            pos = len(MAGIC)
            res.good_bytes = pos

            def skip(bad: str, opcode: int, at_end: int | None) -> int | None:
                """Where to read on after the damaged record at ``pos`` (None: stop)."""
                if at_end is None:
                    q = _resync(mm, pos + 1, size, validate_crcs) \
                        if resync and not res.data_end else None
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
                return q

            while True:
                if pos + 9 > size:
                    res.problem = "truncated record header" if pos < size else \
                        "file ends without footer"
                    return
                opcode, length = struct.unpack_from("<BQ", mm, pos)
                end = pos + 9 + length
                bad = why = ""        # why the scan stops here / why the record is skipped
                record = None
                if end > size:
                    bad = (f"truncated {_opname(opcode)} record at byte {pos} "
                           f"({size - pos} of {9 + length} bytes present)")
                    why = (f"{_opname(opcode)} record at byte {pos} skipped (its length "
                           f"{length} reaches beyond the end of the file)")
                else:
                    try:
                        record = _parse_record(mm[pos:end])
                    except Exception as exc:
                        bad = f"corrupt record at byte {pos}: {type(exc).__name__}: {exc}"
                        why = (f"{_opname(opcode)} record at byte {pos} skipped (it does not "
                               f"parse: {type(exc).__name__}: {exc})")
                if not bad and not res.data_end and _unexpected(record, pos, end, size, res):
                    bad = (f"unexpected {_opname(opcode)} record at byte {pos} in the data "
                           "section")
                    why = (f"{_opname(opcode)} record at byte {pos} skipped (unexpected in "
                           "the data section: a damaged opcode?)")
                note = ""             # damage read past without loss
                if (opcode == Opcode.CHUNK and (bad or not _plausible_at(mm, end, size))) or \
                        (bad and opcode != Opcode.CHUNK and not res.data_end):
                    # a chunk's own fields say where it ends: read it past a damaged length
                    # or opcode (its CRC and decompression prove the content: below for a
                    # chunk opcode, here, with a CRC present, for another one)
                    nat = _chunk_fields_end(mm, pos, size)
                    if nat is not None and (nat != end or opcode != Opcode.CHUNK) and \
                            _plausible_at(mm, nat, size):
                        try:
                            chunk = _parse_record(bytes([Opcode.CHUNK]) + struct.pack(
                                "<Q", nat - pos - 9) + mm[pos + 9:nat])
                            if opcode != Opcode.CHUNK:
                                if not chunk.uncompressed_crc:
                                    raise BagError("no CRC to prove it")
                                breakup_chunk(chunk, validate_crc=True)
                        except Exception:
                            pass
                        else:
                            what = "length" if opcode == Opcode.CHUNK else \
                                f"opcode ({opcode:#04x})"
                            note = (f"CHUNK record at byte {pos} has a damaged {what} "
                                    f"({length} bytes; its fields take {nat - pos - 9}): read "
                                    f"on at byte {nat}")
                            bad = why = ""
                            record, end = chunk, nat
                natural = None if bad or note or isinstance(record, Footer) or \
                    _plausible_at(mm, end, size) else _natural_end(record, pos)
                if natural is not None and natural < end:
                    # no record follows and the fields end before the length says: the
                    # length field grew (the excess parsed as padding)
                    if _plausible_at(mm, natural, size):
                        note = (f"{_opname(opcode)} record at byte {pos} has a damaged length "
                                f"({length} bytes; its fields take {natural - pos - 9}): read "
                                f"on at byte {natural}")
                        end = natural
                    else:
                        bad = (f"{_opname(opcode)} record at byte {pos} has a damaged length "
                               f"({length} bytes: no record follows it)")
                        why = (f"{_opname(opcode)} record at byte {pos} skipped (its length "
                               f"{length} is damaged: no record follows it)")
                inner = None
                if not bad and isinstance(record, Chunk):
                    try:
                        inner = breakup_chunk(record, validate_crc=validate_crcs)
                    except Exception as exc:   # read on at its end if the framing holds
                        bad = f"corrupt chunk at byte {pos} skipped ({type(exc).__name__}: {exc})"
                        nxt = skip(bad, opcode, end if _plausible_at(mm, end, size) else None)
                        if nxt is None:
                            res.problem = bad
                            return
                        pos = nxt
                        continue
                if bad:
                    nxt = skip(why, opcode, None)
                    if nxt is None:
                        res.problem = bad
                        return
                    pos = nxt
                    continue
                if note:
                    res.recovered.append(note)
                records = inner if inner is not None else [record]
                if inner is not None:
                    res.chunks += 1
                for r in records:
                    _collect(res, r, keep_messages)
                    if r is not None:
                        yield r
                pos = end
                res.good_bytes = pos
                if isinstance(record, Footer):
                    res.footer = True
                    if mm[pos:pos + len(MAGIC)] != MAGIC:
                        res.problem = "missing closing magic after the footer"
                    else:
                        res.good_bytes = pos + len(MAGIC)
                    return


def _summary_crc_ok(fh) -> bool:
    """Whether the summary section matches the footer's CRC (True without a CRC or a
    summary; call after :func:`_has_valid_footer`)."""
    size = fh.seek(0, io.SEEK_END)
    fpos = size - len(MAGIC) - _FOOTER_LEN
    fh.seek(fpos)
    _, _, start, _, crc = struct.unpack("<BQQQI", fh.read(_FOOTER_LEN))
    if not crc or not start:
        return True
    if not len(MAGIC) <= start <= fpos:
        return False
    fh.seek(start)
    return zlib.crc32(fh.read(fpos + _FOOTER_LEN - 4 - start)) == crc


def readable_summary(path: str | Path) -> Any:
    """The summary of a file with a valid footer, a summary whose CRC holds and a chunk
    index, else None."""
    try:
        with open(path, "rb") as fh:
            if not _has_valid_footer(fh) or not _summary_crc_ok(fh):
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
            header = None
            if size >= len(MAGIC) + 9:
                _, hlen = struct.unpack_from("<BQ", mm, len(MAGIC))
                try:
                    header = _parse_record(mm[len(MAGIC):len(MAGIC) + 9 + hlen])
                except Exception:
                    header = None
            if not isinstance(header, Header):
                res.recovered.append(f"damaged header record at byte {len(MAGIC)}: profile "
                                     "and library unknown")
                header = Header(profile="", library="")
            _collect(res, header, keep_messages)
            yield header
            for r in list(summary.schemas.values()) + list(summary.channels.values()):
                _collect(res, r, keep_messages)
                yield r
            for idx in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
                start, n = idx.chunk_start_offset, idx.chunk_length
                if start < len(MAGIC) or n < 9 or start + n > size:
                    res.skipped.append(f"chunk index entry for byte {start} ({n} bytes) "
                                       "points outside the file: skipped")
                    res.skipped_chunks += 1
                    continue
                blob = mm[start:start + n]
                opcode, length = struct.unpack_from("<BQ", blob, 0)
                try:
                    if opcode != Opcode.CHUNK or length != n - 9:
                        raise BagError(f"record header opcode {opcode:#04x}, length {length}")
                    record = _parse_record(blob)
                    if not isinstance(record, Chunk):
                        raise BagError(f"a {type(record).__name__} record, not a chunk")
                    fixed = ""
                except Exception as exc:
                    first = f"{type(exc).__name__}: {exc}"
                    try:
                        record = _parse_record(bytes([Opcode.CHUNK]) +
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
                    continue
                if fixed:
                    res.recovered.append(fixed)
                res.chunks += 1
                # its message indexes (not needed to read it: the chunk holds the messages;
                # a damaged one is named, bag-repair writes new ones)
                region_end = start + n + idx.message_index_length
                for cid, off in sorted(idx.message_index_offsets.items(), key=lambda x: x[1]):
                    mi = None
                    if start + n <= off and off + 9 <= region_end:
                        op, ln = struct.unpack_from("<BQ", mm, off)
                        if op == Opcode.MESSAGE_INDEX and off + 9 + ln <= region_end:
                            try:
                                mi = _parse_record(mm[off:off + 9 + ln])
                            except Exception:
                                mi = None
                    if not isinstance(mi, MessageIndex) or mi.channel_id != cid or \
                            _natural_end(mi, off) != off + 9 + ln:
                        res.recovered.append(f"MESSAGE_INDEX record at byte {off} (channel "
                                             f"{cid}) is damaged; its chunk at byte {start} "
                                             "holds the messages")
                for r in inner:
                    _collect(res, r, keep_messages)
                    yield r
            for kind, entries in (("metadata", summary.metadata_indexes),
                                  ("attachment", summary.attachment_indexes)):
                for e in entries:
                    want = Metadata if kind == "metadata" else Attachment
                    try:
                        record = _parse_record(mm[e.offset:e.offset + e.length])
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


def iter_file_records(path: str | Path, result: ScanResult | None = None,
                      validate_crcs: bool = True, keep_messages: bool = False) -> Iterator[Any]:
    """The records of any file: through its chunk index when it has a readable summary
    (:func:`iter_indexed_records`), else by a resynchronising scan (:func:`iter_records`)."""
    summary = readable_summary(path)
    if summary is not None:
        return iter_indexed_records(path, summary, result, validate_crcs, keep_messages)
    return iter_records(path, result, validate_crcs, keep_messages)


def scan(path: str | Path, validate_crcs: bool = True) -> ScanResult:
    """Read a whole file record by record (see :func:`iter_file_records`), keeping every
    message."""
    res = ScanResult()
    for _ in iter_file_records(path, res, validate_crcs, keep_messages=True):
        pass
    return res


def _has_valid_footer(fh) -> bool:
    size = fh.seek(0, io.SEEK_END)
    if size < 2 * len(MAGIC) + _FOOTER_LEN:
        return False
    fh.seek(size - len(MAGIC))
    if fh.read(len(MAGIC)) != MAGIC:
        return False
    fh.seek(size - len(MAGIC) - _FOOTER_LEN)
    head = fh.read(9)
    return head[0] == Opcode.FOOTER and struct.unpack("<Q", head[1:])[0] == _FOOTER_LEN - 9


def _corrupt_chunk(fh, summary) -> bool:
    """Whether any chunk of a complete file fails its CRC (or does not parse)."""
    for idx in summary.chunk_indexes:
        fh.seek(idx.chunk_start_offset)
        blob = fh.read(idx.chunk_length)
        try:
            record = _parse_record(blob)
            if not isinstance(record, Chunk):
                return True
            breakup_chunk(record, validate_crc=True)
        except Exception:
            return True
    return False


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
            # a summary failing its CRC is not trusted: the file is scanned
            complete = _has_valid_footer(fh) and _summary_crc_ok(fh)
        summary = None
        if complete:
            try:
                with open(self.path, "rb") as fh:
                    r = SeekingReader(fh, validate_crcs=True)
                    summary = r.get_summary()
                    self.header = r.get_header()
                    if summary is not None and _corrupt_chunk(fh, summary):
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
            import shutil
            shutil.copyfile(reader.path, target)
    meta = {"rosbag2_bagfile_information": rosbag2_metadata_of(reader)}
    (out / "metadata.yaml").write_text(yaml.safe_dump(meta, sort_keys=False), encoding="utf-8")
    return out
