"""Crafting MCAP files byte by byte, as an attacker would: the records of a real file taken
apart, a chunk's decompressed records edited and the chunk rebuilt (recompressed, its size and
CRC made to match, so that only the reader's own checks stand in the way), files put back
together. Used by tests/test_mcap_strict.py and tests/test_fuzz.py."""
from __future__ import annotations

import struct
import zlib

import zstandard

MAGIC = b"\x89MCAP0\r\n"
CHUNK, MESSAGE, CHANNEL, SCHEMA, FOOTER, DATA_END = 0x06, 0x05, 0x04, 0x03, 0x02, 0x0F


def records(data: bytes) -> list[tuple[int, bytes]]:
    """The top-level (opcode, body) records of a whole MCAP file."""
    assert data[:8] == MAGIC
    out, i = [], 8
    while i + 9 <= len(data):
        op, n = struct.unpack_from("<BQ", data, i)
        out.append((op, data[i + 9: i + 9 + n]))
        i += 9 + n
        if op == FOOTER:
            break
    return out


def record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def file_of(recs: list[tuple[int, bytes]]) -> bytes:
    """An MCAP file of these records (closing magic when the last is a footer)."""
    out = MAGIC + b"".join(record(op, b) for op, b in recs)
    return out + MAGIC if recs and recs[-1][0] == FOOTER else out


def chunk_payload(body: bytes) -> bytes:
    """A chunk record's records, decompressed."""
    (clen,) = struct.unpack_from("<I", body, 28)
    comp = body[32:32 + clen].decode()
    (rlen,) = struct.unpack_from("<Q", body, 32 + clen)
    raw = body[40 + clen: 40 + clen + rlen]
    return zstandard.ZstdDecompressor().decompress(raw) if comp == "zstd" else raw


def chunk(payload: bytes, *, compressed: bytes | None = None, declared: int | None = None,
          crc: int | None = None, compression: str = "zstd") -> bytes:
    """A Chunk record's body holding ``payload``, its size and CRC made to match unless given."""
    if compressed is None:
        compressed = zstandard.ZstdCompressor().compress(payload) if compression == "zstd" else payload
    usize = len(payload) if declared is None else declared
    ucrc = zlib.crc32(payload) if crc is None else crc
    c = compression.encode()
    return struct.pack("<QQQI", 0, 0, usize, ucrc) + struct.pack("<I", len(c)) + c + \
        struct.pack("<Q", len(compressed)) + compressed


def inner(payload: bytes) -> list[tuple[int, bytes]]:
    """The records inside a decompressed chunk."""
    out, i = [], 0
    while i + 9 <= len(payload):
        op, n = struct.unpack_from("<BQ", payload, i)
        out.append((op, payload[i + 9: i + 9 + n]))
        i += 9 + n
    return out


def string(s: bytes) -> bytes:
    return struct.pack("<I", len(s)) + s


def channel(cid: int, topic: bytes, encoding: bytes = b"msgpack", schema_id: int = 0) -> bytes:
    return struct.pack("<HH", cid, schema_id) + string(topic) + string(encoding) + struct.pack("<I", 0)


def message(cid: int, data: bytes, seq: int = 1, t: int = 1) -> bytes:
    return struct.pack("<HIQQ", cid, seq, t, t) + data


def replace_chunks(data: bytes, edit, *, keep_tail: bool = True) -> bytes:
    """The file with every chunk's decompressed records passed through ``edit(payload, k)``
    (k: the chunk's index) and the chunk rebuilt; ``keep_tail``: keep the data end, summary and
    footer (their offsets now stale), else cut the file after the last chunk."""
    out, k = [], 0
    for op, body in records(data):
        if op == CHUNK:
            body = chunk(edit(chunk_payload(body), k))
            k += 1
        elif op == DATA_END and not keep_tail:
            break
        out.append((op, body))
    return file_of(out)


def zeros_zstd(total: int, *, content_size: bool = True, block: int = 64 << 20) -> bytes:
    """``total`` zero bytes zstd-compressed, without ever holding them (a decompression bomb)."""
    cctx = zstandard.ZstdCompressor(level=1, write_content_size=content_size)
    co = cctx.compressobj(size=total if content_size else -1)
    zero = bytes(block)
    parts, left = [], total
    while left:
        n = min(left, block)
        parts.append(co.compress(zero if n == block else bytes(n)))
        left -= n
    parts.append(co.flush())
    return b"".join(parts)
