"""The framing of MCAP records, without ROS: the file's magic and footer, one record
parsed from its bytes, where a record's own fields say it ends, whether a record can begin
at a byte, and the next byte where valid records begin again after damage (the
primitives of the record scans in :mod:`density_planner_ros.bag.records`).
"""
from __future__ import annotations

import io
import re
import struct
import zlib
from typing import Any

from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, DataEnd, MessageIndex, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

MAGIC = b"\x89MCAP0\r\n"
_FOOTER_LEN = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc


def parse_record(blob: bytes) -> Any:
    """One MCAP record (opcode + length + body) parsed by the mcap library."""
    return next(iter(StreamReader(io.BytesIO(blob), skip_magic=True, emit_chunks=True).records))


def opname(opcode: int) -> str:
    try:
        return Opcode(opcode).name
    except ValueError:
        return hex(opcode)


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


def natural_end(record: Any, pos: int) -> int | None:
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


def chunk_fields_end(mm: Any, pos: int, size: int) -> int | None:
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


def plausible_at(mm: Any, q: int, size: int) -> bool:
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
            rec = parse_record(mm[q:end])
            if isinstance(rec, Chunk):
                breakup_chunk(rec, validate_crc=validate_crcs)
                return True
        except Exception:
            return False
        if isinstance(rec, DataEnd):
            return True
        q = end
    return True


def next_valid_record(mm: Any, start: int, size: int, validate_crcs: bool) -> int | None:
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


def summary_trusted(fh) -> bool:
    """Whether an open file ends in a valid footer and its summary section matches the
    footer's CRC (a summary failing its CRC is not trusted: the file is scanned)."""
    return _has_valid_footer(fh) and _summary_crc_ok(fh)


def summary_fails_crc(fh) -> bool:
    """Whether an open file ends in a valid footer whose CRC its summary section fails
    (flipped bytes in the summary: its records may still read one by one)."""
    return _has_valid_footer(fh) and not _summary_crc_ok(fh)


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
