"""MCAP log of a run: the writer the recorder uses and the reader replay and ``--check`` use.

Layout of a nashnet MCAP file (profile ``nashnet``):

* one **schema** record shared by every channel: name ``wire.SCHEMA_NAME``, encoding
  ``jsonschema``, data = the JSON of ``wire.SCHEMA``;
* one **channel** per Zenoh key expression (the full key, e.g. ``nashnet/run1/out/3``),
  created on its first message, message encoding ``msgpack``;
* **messages**: the wire bytes exactly as they arrived; ``log_time`` = receive time (ns since
  the Unix epoch), ``publish_time`` = the sender's ``stamp`` when the bytes are a msgpack map
  with an integer ``stamp`` (else the receive time), ``sequence`` = 1, 2, 3 ... per channel;
* **metadata** records, written at open so that a killed recorder keeps them: whatever the
  caller passes (see :func:`run_metadata` for the names replay understands), and at a clean
  close a final ``counts`` record (topic -> number of messages written on it);
* **attachments** (the scenario file).

Chunks are zstd-compressed; the writer closes the chunk in progress and flushes it to the
operating system at least every ``flush_interval`` seconds (default 0.5 s), so a SIGKILLed
recorder loses at most that much.  Python's buffered file and python-mcap's chunk builder are
the only places data waits; once ``Writer.flush()`` has run, the bytes are in the page cache and
survive the death of the process (``fsync`` additionally makes them survive a power loss).

Reading: :func:`read_log` opens the file with python-mcap's seeking reader to get the summary
(present only in a cleanly closed file), then walks the data section record by record, stopping
at the first record that is not complete; every complete chunk of a truncated file is recovered.
One code path serves clean and truncated files; for a clean one the message count read is
checked against the summary's statistics.
"""

from __future__ import annotations

import io
import json
import os
import struct
import subprocess
import time
import zlib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, BinaryIO

from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, MessageIndex, Schema
from mcap.writer import CompressionType, Writer

from nashnet import settings
from nashnet.core import wire
from nashnet.core.hotpath import stamp_of
from . import transcode

MCAP_MAGIC = b"\x89MCAP0\r\n"
PROFILE = "nashnet"
MESSAGE_ENCODING = "msgpack"  # the wire's, and the record's before issue 22 (still readable, still writable)
SCHEMA_ENCODING = "jsonschema"
COUNTS_METADATA = "counts"
ENCODINGS = ("json", "msgpack")
DEFAULT_ENCODING = "json"  # what Foxglove, Lichtblick and every MCAP reader decode (recorder/transcode.py)

__all__ = [
    "COUNTS_METADATA",
    "LogAttachment",
    "LoggedMessage",
    "McapLog",
    "McapLogReader",
    "McapLogWriter",
    "check",
    "read_log",
    "run_metadata",
    "stamp_of",
]


def _library_id() -> str:
    try:
        from importlib.metadata import version

        return f"nashnet {version('nashnet')}"
    except Exception:  # pragma: no cover - not installed
        return "nashnet"


def _schema_bytes() -> tuple[str, bytes]:
    from nashnet.core import wire

    if hasattr(wire, "schema_json"):
        return wire.SCHEMA_NAME, wire.schema_json()
    schema = wire.SCHEMA
    if isinstance(schema, (bytes, bytearray)):
        data = bytes(schema)
    elif isinstance(schema, str):
        data = schema.encode()
    else:
        data = json.dumps(schema, sort_keys=True, separators=(",", ":")).encode()
    return wire.SCHEMA_NAME, data



def wire_kinds() -> frozenset:
    """The record kinds that have a JSON schema of their own (all but ``tap``: the recorder
    writes a tap's items, never the tap)."""
    from nashnet.core import wire

    return frozenset(wire.KINDS) - {"tap"}


_MSG_RECORD = struct.Struct("<BQHIQQ")  # MCAP message record: opcode, length, channel, sequence, log, publish


def _fast_path(writer: Writer, chunk_size: int) -> tuple | None:
    """(chunk builder, statistics, the chunk's record builder, chunk size) of python-mcap's ``Writer`` if they
    are what :meth:`McapLogWriter.write_many` was written against, else None."""
    chunk = getattr(writer, "_Writer__chunk_builder", None)
    stats = getattr(writer, "_Writer__statistics", None)
    rec = getattr(chunk, "record_writer", None)
    buf = getattr(rec, "_buffer", None)
    need = ("message_indices", "num_messages", "message_start_time", "message_end_time", "count")
    if chunk is None or stats is None or not isinstance(buf, io.BytesIO) or \
            not all(hasattr(chunk, a) for a in need) or \
            not all(hasattr(stats, a) for a in ("channel_message_counts", "message_count", "message_start_time",
                                                 "message_end_time")) or \
            not callable(getattr(writer, "_Writer__maybe_finalize_chunk", None)):
        return None
    return chunk, stats, rec, chunk_size


@dataclass(frozen=True)
class LogAttachment:
    name: str
    data: bytes
    media_type: str = "application/octet-stream"
    create_time: int = 0
    log_time: int = 0


def _as_attachment(a: Any) -> LogAttachment:
    if isinstance(a, LogAttachment):
        return a
    if isinstance(a, Attachment):
        return LogAttachment(a.name, bytes(a.data), a.media_type, a.create_time, a.log_time)
    if isinstance(a, Mapping):
        return LogAttachment(**a)
    if isinstance(a, (str, os.PathLike)):
        p = os.fspath(a)
        with open(p, "rb") as f:
            data = f.read()
        media = "application/toml" if p.endswith(".toml") else "application/octet-stream"
        st = os.stat(p)
        return LogAttachment(os.path.basename(p), data, media, int(st.st_mtime_ns), time.time_ns())
    name, data, *rest = a
    return LogAttachment(name, bytes(data), *rest)


def run_metadata(
    *,
    run: str | None = None,
    name: str | None = None,
    scenario_text: str | None = None,
    scenario_path: str | None = None,
    ne: Iterable[float] | None = None,
    n_players: int | None = None,
    edges: Iterable[Iterable[int]] | None = None,
    algorithm: Mapping[str, Any] | None = None,
    schedule: Iterable[Any] | None = None,
    versions: Mapping[str, str] | None = None,
    **extra: Mapping[str, Any],
) -> dict[str, dict[str, str]]:
    """Metadata records in the form replay reads them (every value a string).

    ``run``: {"run", "name"}; ``scenario``: {"toml", "path"}; ``ne``: {"x": JSON list};
    ``graph``: {"n": N, "edges": JSON list of [i, j] (i receives from j)};
    ``algorithm``: the [algorithm] table with at least ``kind`` (resilient | baseline) and
    ``step``; ``schedule``: {"intervals": JSON list of {edge, start, duration} or lists};
    ``versions``: package -> version.  ``extra`` adds further records (values JSON-encoded
    unless already strings).
    """

    def s(v: Any) -> str:
        return v if isinstance(v, str) else json.dumps(v)

    md: dict[str, dict[str, str]] = {}
    if run is not None or name is not None:
        md["run"] = {k: v for k, v in (("run", run), ("name", name)) if v is not None}
    if scenario_text is not None or scenario_path is not None:
        md["scenario"] = {}
        if scenario_text is not None:
            md["scenario"]["toml"] = scenario_text
        if scenario_path is not None:
            md["scenario"]["path"] = str(scenario_path)
    if ne is not None:
        md["ne"] = {"x": json.dumps([float(v) for v in ne])}
    if edges is not None or n_players is not None:
        md["graph"] = {}
        if n_players is not None:
            md["graph"]["n"] = str(int(n_players))
        if edges is not None:
            md["graph"]["edges"] = json.dumps([[int(i), int(j)] for i, j in edges])
    if algorithm is not None:
        md["algorithm"] = {str(k): s(v) for k, v in algorithm.items()}
    if schedule is not None:
        md["schedule"] = {"intervals": json.dumps(list(schedule), default=_json_default)}
    if versions is not None:
        md["versions"] = {str(k): str(v) for k, v in versions.items()}
    for rec_name, rec in extra.items():
        md[rec_name] = {str(k): s(v) for k, v in rec.items()}
    return md


def _json_default(o: Any) -> Any:
    if hasattr(o, "tolist"):
        return o.tolist()
    if hasattr(o, "__dict__"):
        return o.__dict__
    if isinstance(o, tuple):
        return list(o)
    return str(o)


class McapLogWriter:
    """Writes received wire messages to an MCAP file, one channel per key expression.

    Not thread-safe: one thread (the recorder's writer loop) owns it.
    """

    # a benchmark's floor of recording: every message counted as written, none written
    # (bench_floor.py --record --ab-patch nashnet.recorder.mcap_log:McapLogWriter.count_only=true)
    count_only = False

    def __init__(
        self,
        path: str | os.PathLike,
        metadata: Mapping[str, Mapping[str, str]] | None = None,
        attachments: Iterable[Any] = (),
        *,
        chunk_size: int = 1 << 20,
        compression: str = "zstd",
        flush_interval: float = 0.5,
        fsync: bool = False,
        encoding: str = DEFAULT_ENCODING,
        signer: Any = None,
    ) -> None:
        if encoding not in ENCODINGS:
            raise ValueError(f"encoding must be one of {', '.join(ENCODINGS)}, not {encoding!r}")
        self.encoding = encoding
        self.path = os.fspath(path)
        # the recorder's credentials (.cert, .key, .ca PEM texts): close() signs the file with them
        # (recorder/signing.py); None: unsigned
        self.signer = signer
        self._run = (metadata or {}).get("run", {}).get("run")
        self.signature_error: str | None = None
        self._file: BinaryIO = open(self.path, "wb")
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=comp)
        self._writer.start(profile=PROFILE, library=_library_id())
        self._json = encoding == "json"
        if self._json:  # a schema per record kind, registered with its first channel
            self._schema_ids: dict[str, int] = {}
            self._raw: dict[str, int] = {}  # topic -> its nashnet.raw channel (messages that are not JSON)
            self._kinds: dict[str, str | None] = {}  # topic -> record kind (transcode.kind_of_topic)
            self._log_cid: int | None = None
            self._log_seq = 0
            self.raw_messages = 0
            self.log_messages = 0
        else:
            schema_name, schema_data = _schema_bytes()
            self._schema_id = self._writer.register_schema(schema_name, SCHEMA_ENCODING, schema_data)
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._flush_ns = int(flush_interval * 1e9)
        self._fsync = fsync
        self._last_flush = time.time_ns()
        self.messages = 0
        self.unstamped = 0  # messages with no decodable stamp: their publish time is the log time
        self.flushes = 0
        self.closed = False
        # NASHNET_MCAP_BATCH=0: write_many goes message by message through write (the A/B of
        # bench_floor.py --record --ab-env)
        self._fast = _fast_path(self._writer, chunk_size) if settings.get().mcap_batch else None
        for name, rec in (metadata or {}).items():
            self.write_metadata(name, rec)
        for a in attachments:
            self.add_attachment(_as_attachment(a))
        # Header, schema, metadata and attachments are on disk before the first message.
        self.flush()

    # -- writing ---------------------------------------------------------------------------
    def _schema(self, kind: str) -> int:
        sid = self._schema_ids.get(kind)
        if sid is None:
            name, data = transcode.schema_for(kind)
            sid = self._schema_ids[kind] = self._writer.register_schema(name, SCHEMA_ENCODING, data)
        return sid

    def channel_id(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            if not self._json:
                cid = self._writer.register_channel(topic, MESSAGE_ENCODING, self._schema_id)
            else:
                kind = self._kinds[topic] = transcode.kind_of_topic(topic)
                if kind in wire_kinds():
                    cid = self._writer.register_channel(topic, transcode.JSON_ENCODING, self._schema(kind))
                else:  # not a nashnet key kind: every message on it is raw
                    cid = self.raw_channel_id(topic)
            self._channels[topic] = cid
            self._seq[topic] = 0
        return cid

    def raw_channel_id(self, topic: str) -> int:
        cid = self._raw.get(topic)
        if cid is None:
            cid = self._raw[topic] = self._writer.register_channel(topic, transcode.JSON_ENCODING, self._schema("raw"))
        return cid

    def _to_record(self, topic: str, cid: int, data: bytes) -> tuple[int, bytes]:
        """(channel, bytes to write) of wire message ``data`` on ``topic`` in this file's encoding."""
        if not self._json:
            return cid, data
        js = transcode.to_json(self._kinds[topic], data)
        if js is None:
            self.raw_messages += 1
            return self.raw_channel_id(topic), transcode.raw_json(data)
        return cid, js

    def _write_each(self, items: Iterable[tuple[str, bytes, int]]) -> int:
        """write_many through write: flushing by this host's clock, as the batch path does."""
        every, self._flush_ns = self._flush_ns, 1 << 62
        n = 0
        try:
            for topic, data, t in items:
                self.write(topic, data, t)
                n += 1
        finally:
            self._flush_ns = every
        if time.time_ns() - self._last_flush >= every:
            self.flush()
        return n

    def _write_around_events(self, items: list) -> int:
        """write_many of a json batch that holds events: each event through :meth:`write`
        (which puts it on P/log too, right after its message), the runs between them through
        the batch path; flushing by this host's clock, as the batch path does."""
        every, self._flush_ns = self._flush_ns, 1 << 62
        kinds, events = self._kinds, transcode.EVENT_KINDS
        n, run = 0, []
        try:
            for it in items:
                if kinds[it[0]] in events:
                    if run:
                        n += self.write_many(run)
                        run = []
                    self.write(*it)
                    n += 1
                else:
                    run.append(it)
            if run:
                n += self.write_many(run)
        finally:
            self._flush_ns = every
        if time.time_ns() - self._last_flush >= every:
            self.flush()
        return n

    def _convert_batch(self, items: list) -> list | None:
        """(topic, log time, channel, bytes to write, wire bytes) of each item, or None when one
        of them needs a raw channel not yet registered (registering it here would put its record
        before messages that :meth:`write` puts it after)."""
        to_json, raw_json, raw, kinds, channels = transcode.to_json, transcode.raw_json, self._raw, self._kinds, self._channels
        out = []
        n_raw = 0
        for topic, data, t in items:
            js = to_json(kinds[topic], data)
            if js is None:
                rc = raw.get(topic)
                if rc is None:
                    return None
                n_raw += 1
                out.append((topic, t, rc, raw_json(data), data))
            else:
                out.append((topic, t, channels[topic], js, data))
        self.raw_messages += n_raw
        return out

    def _log_event(self, topic: str, data: bytes, log_time: int) -> None:
        """An attack or a report also as foxglove.Log on P/log (Foxglove's Log panel)."""
        ev = transcode.log_event(topic, data, log_time)
        if ev is None:
            return
        if self._log_cid is None:
            prefix = topic.split("/", 2)
            self._log_cid = self._writer.register_channel("/".join(prefix[:2] + [transcode.LOG_TOPIC]),
                                                          transcode.JSON_ENCODING, self._schema("log"))
        self._log_seq += 1
        self.log_messages += 1
        self._writer.add_message(self._log_cid, log_time=log_time, data=ev, publish_time=log_time,
                                 sequence=self._log_seq & 0xFFFFFFFF)

    def write(self, topic: str, data: bytes, log_time: int, publish_time: int | None = None) -> int:
        """Append one message; returns its sequence number on the channel (1-based)."""
        cid = self._channels.get(topic)
        if cid is None:
            cid = self.channel_id(topic)
        seq = self._seq[topic] + 1
        self._seq[topic] = seq
        if publish_time is None:
            publish_time = stamp_of(data)
            if publish_time is None:
                publish_time = log_time
                self.unstamped += 1
        self.messages += 1
        if self.count_only:
            return seq
        if self._json:
            wcid, wdata = self._to_record(topic, cid, data)
            self._writer.add_message(wcid, log_time=log_time, data=wdata, publish_time=publish_time,
                                     sequence=seq & 0xFFFFFFFF)
            if wcid == cid and self._kinds[topic] in transcode.EVENT_KINDS:
                self._log_event(topic, data, log_time)
        else:
            self._writer.add_message(cid, log_time=log_time, data=data, publish_time=publish_time,
                                     sequence=seq & 0xFFFFFFFF)
        if log_time - self._last_flush >= self._flush_ns:
            self.flush()
        return seq

    def write_many(self, items: Iterable[tuple[str, bytes, int]]) -> int:
        """Append ``(topic, data, log_time)`` messages in order (publish time: the message's own
        stamp, else the log time), as :meth:`write` would one by one; returns how many.

        The same bytes on disk as :meth:`write` (tests/test_recorder_mcap.py compares the files),
        at a fraction of its CPU (bench/bench_recorder.py times both): python-mcap builds a
        record object and makes six small writes per
        message, which made its ``add_message`` the recorder's largest cost once the jammer's
        taps came in batches. The records go straight into python-mcap's open chunk, with its
        message index and statistics kept as ``add_message`` keeps them; with a python-mcap
        whose internals are not the ones this was written for, it falls back to :meth:`write`.
        """
        fast = self._fast
        if self._json and fast is not None and not self.count_only:
            items = items if type(items) is list else list(items)
            kinds, events = self._kinds, transcode.EVENT_KINDS
            for topic in dict.fromkeys(it[0] for it in items):  # new channels first, as below
                if topic not in kinds:
                    self.channel_id(topic)
            if any(kinds[it[0]] in events for it in items):
                return self._write_around_events(items)
        if fast is None or self.count_only:
            return self._write_each(items)
        chunk, stats, rec, chunk_size = fast
        items = items if type(items) is list else list(items)
        channels = self._channels
        # new channels first: registering one may end the open chunk, never in mid-batch
        for topic in dict.fromkeys(it[0] for it in items):  # in order of first appearance, as write does
            if topic not in channels:
                self.channel_id(topic)
        if self._json:  # the records' bytes first
            conv = self._convert_batch(items)
            if conv is None:  # a message that needs a raw channel not there yet: as write does it
                return self._write_each(items)
            items = conv
        else:
            items = [(topic, t, channels[topic], data, data) for topic, data, t in items]
        pack, seqs, indices = _MSG_RECORD.pack, self._seq, chunk.message_indices
        counts = stats.channel_message_counts
        write, tell = rec._buffer.write, rec._buffer.tell  # the chunk's buffer: a new one each chunk
        n = unstamped = 0
        lo = hi = None
        for topic, t, cid, data, wire_data in items:
            seq = seqs[topic] + 1
            seqs[topic] = seq
            pt = stamp_of(wire_data)
            if pt is None:
                pt = t
                unstamped += 1
            idx = indices.get(cid)
            if idx is None:
                idx = indices[cid] = MessageIndex(channel_id=cid, records=[])
            idx.records.append((t, tell()))
            write(pack(Opcode.MESSAGE, 22 + len(data), cid, seq & 0xFFFFFFFF, t, pt))
            write(data)
            counts[cid] += 1
            if lo is None:
                lo = hi = t
            elif t < lo:
                lo = t
            elif t > hi:
                hi = t
            n += 1
        if not n:
            return 0
        # the chunk's and the file's time range and counts, as add_message keeps them
        chunk.message_start_time = lo if chunk.num_messages == 0 else min(chunk.message_start_time, lo)
        chunk.message_end_time = max(chunk.message_end_time, hi)
        chunk.num_messages += n
        stats.message_start_time = lo if stats.message_count == 0 else min(stats.message_start_time, lo)
        stats.message_end_time = max(stats.message_end_time, hi)
        stats.message_count += n
        self.messages += n
        self.unstamped += unstamped
        if chunk.count > chunk_size:
            self._writer._Writer__maybe_finalize_chunk()
        # by this host's clock, not the items' log times: those are the jammer's, and a jammer on
        # another host whose clock is off would otherwise flush every batch, or never
        if time.time_ns() - self._last_flush >= self._flush_ns:
            self.flush()
        return n

    def write_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        self._writer.add_metadata(name, {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in data.items()})

    def add_attachment(self, a: Any) -> None:
        a = _as_attachment(a)
        self._writer.add_attachment(
            create_time=a.create_time, log_time=a.log_time or time.time_ns(), name=a.name, media_type=a.media_type, data=a.data
        )

    def maybe_flush(self, now_ns: int | None = None) -> bool:
        """Flush if the flush interval has passed since the last flush (call when idle)."""
        now_ns = time.time_ns() if now_ns is None else now_ns
        if now_ns - self._last_flush >= self._flush_ns:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Close the chunk in progress and hand everything to the OS (and the disk if fsync)."""
        self._writer.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self._last_flush = time.time_ns()
        self.flushes += 1

    @property
    def counts(self) -> dict[str, int]:
        return dict(self._seq)

    def close(self, final_metadata: Mapping[str, Mapping[str, str]] | None = None,
              counts: Mapping[str, int] | None = None) -> dict[str, int]:
        """Write the ``counts`` record (and any other final metadata), the summary, and close.
        ``counts``: the messages the file holds by topic when that is not what was written (a
        spool whose taps hold many messages each); default, what was written."""
        if self.closed:
            return self.counts
        counts = self.counts if counts is None else dict(counts)
        if self.signer is not None:
            self._writer.flush()  # the last chunk before the metadata: everything signed is on disk
        for name, rec in (final_metadata or {}).items():
            self.write_metadata(name, rec)
        self._writer.add_metadata(COUNTS_METADATA, {k: str(v) for k, v in sorted(counts.items())})
        if self.signer is not None:
            self._sign(counts)
        self._writer.finish()
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self._file.close()
        self.closed = True
        return counts

    def _sign(self, counts: Mapping[str, int]) -> None:
        """The ``signature`` record over every record written so far (recorder/signing.py). A
        failure (openssl missing) leaves the file unsigned, said in ``signature_error``."""
        from . import signing

        self._writer.flush()
        end = self._file.tell()
        try:
            rec = signing.signature_record(self.path, end, counts, self._run, self.signer.cert, self.signer.key,
                                           self.signer.ca)
        except (signing.SigningError, OSError, subprocess.SubprocessError) as e:
            self.signature_error = str(e)
            return
        self._writer.add_metadata(signing.SIGNATURE_METADATA, rec)

    def __enter__(self) -> McapLogWriter:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# -- reading ---------------------------------------------------------------------------------


class LoggedMessage(tuple):
    """(topic, log_time, publish_time, sequence, data) - a plain tuple with names."""

    __slots__ = ()
    _fields = ("topic", "log_time", "publish_time", "sequence", "data")

    def __new__(cls, topic: str, log_time: int, publish_time: int, sequence: int, data: bytes):
        return tuple.__new__(cls, (topic, log_time, publish_time, sequence, data))

    topic = property(lambda self: self[0])
    log_time = property(lambda self: self[1])
    publish_time = property(lambda self: self[2])
    sequence = property(lambda self: self[3])
    data = property(lambda self: self[4])

    def __repr__(self) -> str:
        return f"LoggedMessage(topic={self[0]!r}, log_time={self[1]}, publish_time={self[2]}, sequence={self[3]}, data=<{len(self[4])} bytes>)"


@dataclass
class McapLog:
    path: str
    messages: list[LoggedMessage] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: list[LogAttachment] = field(default_factory=list)
    schemas: dict[str, str] = field(default_factory=dict)  # name -> encoding
    closed_cleanly: bool = False
    file_size: int = 0
    recovered_bytes: int = 0  # bytes of complete records read from the start of the file
    chunks: int = 0  # complete chunks read
    bad_chunks: int = 0  # complete by length but undecodable (CRC, decompression): skipped
    orphan_messages: int = 0  # messages whose channel record was not found
    derived_messages: int = 0  # messages on channels derived from others (foxglove.Log on P/log): not read
    undecodable: int = 0  # messages on a json channel whose JSON would not turn back into wire bytes
    encodings: dict[str, int] = field(default_factory=dict)  # message encoding -> channels
    _channel_ids: set = field(default_factory=set, repr=False)
    error: str | None = None  # why reading stopped before a footer, if it did
    summary_messages: int | None = None  # message count in the summary (clean files)
    dropped_metadata: list[str] = field(default_factory=list)  # crafted or oversized fields, ignored
    malformed: dict[str, int] = field(default_factory=dict)  # record kind -> records skipped (they did not parse)
    skipped: list[str] = field(default_factory=list)  # the first few of them: where and why
    chunk_errors: list[str] = field(default_factory=list)  # the first few bad chunks: where and why

    @property
    def counts(self) -> dict[str, int]:
        c: dict[str, int] = {}
        for m in self.messages:
            c[m[0]] = c.get(m[0], 0) + 1
        return c

    @property
    def lost_bytes(self) -> int:
        return self.file_size - self.recovered_bytes


_MESSAGE = int(Opcode.MESSAGE)
_CHANNEL = int(Opcode.CHANNEL)
_SCHEMA = int(Opcode.SCHEMA)
_MSG_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time (22 bytes)
_REC_HEAD = struct.Struct("<BQ")
_CHUNK_HEAD = struct.Struct("<QQQI")  # message start/end time, uncompressed size, uncompressed crc
_U16 = struct.Struct("<H").unpack_from
_U32 = struct.Struct("<I").unpack_from
_U64 = struct.Struct("<Q").unpack_from

# Decompression is bounded: the sizes a chunk declares are the file's word, not a fact. A chunk
# may hold at most MAX_CHUNK_BYTES once decompressed (the recorder's chunks are 1 MiB and one
# message more), never more than it declares, and the whole file at most BOMB_FLOOR plus
# MAX_RATIO times the compressed bytes read so far (the recorder's zstd chunks are 7-10x:
# a 65 KB file that inflates to 2 GiB is ~33,000x). The decompressor runs streaming, so a
# refused chunk costs at most its limit in memory, whatever its zstd frame header says.
MAX_CHUNK_BYTES = 64 << 20
MAX_RATIO = 100
BOMB_FLOOR = 64 << 20
MAX_MALFORMED_PER_CHUNK = 1000  # past this many malformed records a chunk is garbage: the rest is skipped


class Malformed(McapError):
    """One record that does not parse: skipped and counted by kind."""

    def __init__(self, kind: str, reason: str) -> None:
        super().__init__(f"{kind}: {reason}")
        self.kind, self.reason = kind, reason


class ChunkRefused(McapError):
    """A chunk that is not read at all (damaged, or larger than the reader's bounds)."""


def _string(body: bytes, pos: int, kind: str, what: str) -> tuple[str, int]:
    if pos + 4 > len(body):
        raise Malformed(kind, f"ends before its {what}'s length")
    (n,) = _U32(body, pos)
    end = pos + 4 + n
    if end > len(body):
        raise Malformed(kind, f"{what} of {n} bytes runs past the record's {len(body)}")
    try:
        return bytes(body[pos + 4 : end]).decode("utf-8"), end
    except UnicodeDecodeError as e:
        raise Malformed(kind, f"{what} is not UTF-8 (byte {e.start})") from None


def _parse_channel(body: bytes) -> tuple[int, int, str, str]:
    """(id, schema id, topic, message encoding) of a Channel record's body, strictly."""
    if len(body) < 4:
        raise Malformed("channel record", f"{len(body)} bytes, shorter than its ids")
    cid, sid = _U16(body, 0), _U16(body, 2)
    topic, pos = _string(body, 4, "channel record", "topic")
    enc, pos = _string(body, pos, "channel record", "message encoding")
    if pos + 4 > len(body):
        raise Malformed("channel record", "ends before its metadata's length")
    (mlen,) = _U32(body, pos)
    end = pos + 4 + mlen
    if end > len(body):
        raise Malformed("channel record", f"metadata of {mlen} bytes runs past the record")
    pos += 4
    while pos < end:
        _, pos = _string(body[:end], pos, "channel record", "metadata key")
        _, pos = _string(body[:end], pos, "channel record", "metadata value")
    if not topic:
        raise Malformed("channel record", "empty topic")
    return cid[0], sid[0], topic, enc


def _parse_schema(body: bytes) -> tuple[int, str, str]:
    """(id, name, encoding) of a Schema record's body, strictly (the data is not needed)."""
    if len(body) < 2:
        raise Malformed("schema record", f"{len(body)} bytes, shorter than its id")
    (sid,) = _U16(body, 0)
    name, pos = _string(body, 2, "schema record", "name")
    enc, pos = _string(body, pos, "schema record", "encoding")
    if pos + 4 > len(body) or pos + 4 + _U32(body, pos)[0] > len(body):
        raise Malformed("schema record", "data runs past the record")
    return sid, name, enc


def _string_map(body: bytes, pos: int, kind: str) -> tuple[dict[str, str], int]:
    if pos + 4 > len(body):
        raise Malformed(kind, "ends before its map's length")
    (mlen,) = _U32(body, pos)
    end = pos + 4 + mlen
    if end > len(body):
        raise Malformed(kind, f"map of {mlen} bytes runs past the record")
    pos += 4
    out: dict[str, str] = {}
    inner = body[:end]
    while pos < end:
        k, pos = _string(inner, pos, kind, "key")
        v, pos = _string(inner, pos, kind, "value")
        out[k] = v
    return out, end


def _digits(s: str) -> bool:
    """s is a whole number int() reads: ASCII digits only (str.isdigit also takes '¹', which int refuses)."""
    return s.isascii() and s.isdigit()


def _parse_metadata(body: bytes) -> tuple[str, dict[str, str]]:
    name, pos = _string(body, 0, "metadata record", "name")
    rec, _ = _string_map(body, pos, "metadata record")
    return name, rec


def _parse_attachment(body: bytes) -> LogAttachment:
    kind = "attachment record"
    if len(body) < 16:
        raise Malformed(kind, f"{len(body)} bytes, shorter than its times")
    log_time, create_time = _U64(body, 0)[0], _U64(body, 8)[0]
    name, pos = _string(body, 16, kind, "name")
    media, pos = _string(body, pos, kind, "media type")
    if pos + 8 > len(body):
        raise Malformed(kind, "ends before its data's length")
    (n,) = _U64(body, pos)
    if pos + 8 + n + 4 > len(body):
        raise Malformed(kind, f"data of {n} bytes runs past the record")
    data = bytes(body[pos + 8 : pos + 8 + n])
    (crc,) = _U32(body, pos + 8 + n)
    if crc and zlib.crc32(body[: pos + 8 + n]) != crc:
        raise Malformed(kind, f"{name[:60]!r}: CRC mismatch")
    return LogAttachment(name, data, media, create_time, log_time)


def _decompress(kind: str, data: bytes, usize: int, budget: int) -> bytes:
    """``data`` decompressed, at most ``min(usize, budget)`` bytes of output ever held: more
    refuses the chunk (ChunkRefused) before it is allocated."""
    limit = min(usize, budget)
    if kind == "zstd":
        import zstandard

        try:
            # streaming, so the frame header's content size is not trusted either
            reader = zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True)
            parts, got = [], 0
            while got <= limit:  # read() may return less than asked before the end
                more = reader.read(min(limit + 1 - got, 1 << 22))
                if not more:
                    break
                parts.append(more)
                got += len(more)
            out = b"".join(parts)
        except zstandard.ZstdError as e:
            raise ChunkRefused(f"zstd: {e}") from None
    elif kind == "lz4":
        try:
            import lz4.frame
        except ImportError:
            raise ChunkRefused("lz4 chunk, and the lz4 package is not installed") from None
        try:
            d = lz4.frame.LZ4FrameDecompressor()
            out = d.decompress(data, max_length=limit + 1)
        except RuntimeError as e:
            raise ChunkRefused(f"lz4: {e}") from None
    else:
        out = data
    if len(out) > limit:
        if limit == usize:
            raise ChunkRefused(f"decompresses to more than the {usize} bytes it declares")
        raise ChunkRefused(f"refused: would decompress past {_mib(budget)} (a chunk may hold "
                           f"{_mib(MAX_CHUNK_BYTES)}, the file {MAX_RATIO}x its compressed bytes): a decompression bomb?")
    return bytes(out)


def _mib(n: int) -> str:
    return f"{n / (1 << 20):.4g} MiB"


def _chunk_data(body: bytes, budget: int = MAX_CHUNK_BYTES) -> bytes:
    """The records of one Chunk record's body, decompressed (never more than ``budget`` bytes of
    output) and CRC-checked. Raises ChunkRefused for a chunk not read at all."""
    if len(body) < 40:
        raise ChunkRefused(f"chunk record of {len(body)} bytes, shorter than its header")
    _, _, usize, ucrc = _CHUNK_HEAD.unpack_from(body)
    (clen,) = _U32(body, 28)
    if 32 + clen + 8 > len(body):
        raise ChunkRefused("chunk's compression name runs past the record")
    try:
        compression = bytes(body[32 : 32 + clen]).decode()
    except UnicodeDecodeError:
        raise ChunkRefused("chunk's compression name is not UTF-8") from None
    if compression not in ("zstd", "lz4", ""):
        raise ChunkRefused(f"unsupported chunk compression {compression[:40]!r}")
    pos = 32 + clen
    (rlen,) = _U64(body, pos)
    data = body[pos + 8 : pos + 8 + rlen]
    if len(data) != rlen:
        raise ChunkRefused("chunk records truncated")
    if usize > MAX_CHUNK_BYTES:
        raise ChunkRefused(f"refused: declares {usize} bytes uncompressed, more than the {_mib(MAX_CHUNK_BYTES)} "
                           "a chunk may hold (not decompressed)")
    if usize > budget:
        raise ChunkRefused(f"refused: declares {usize} bytes uncompressed, past what the file may inflate to "
                           f"({MAX_RATIO}x its compressed bytes): a decompression bomb?")
    data = _decompress(compression, data, usize, budget)
    if len(data) != usize:
        raise ChunkRefused(f"chunk decompressed to {len(data)} bytes, expected {usize}")
    if ucrc and zlib.crc32(data) != ucrc:
        raise ChunkRefused("chunk CRC mismatch")
    return data


_BAD = -1  # the "opcode" _iter_chunk gives a record that does not fit (its body: the Malformed)


def _iter_chunk(data: bytes) -> Iterator[tuple[int, Any]]:
    """(opcode, record body) of each record in a decompressed chunk, one at a time (a crafted
    chunk of millions of tiny records is never held as a list), or (_BAD, Malformed) for one
    that does not fit: an opcode a chunk may not hold, or a record past the chunk's end.

    Hand-rolled (python-mcap's ``breakup_chunk`` builds a dataclass per record and is ~4x slower).
    """
    unpack = _REC_HEAD.unpack_from
    i, end = 0, len(data)
    while i < end:
        if i + 9 > end:
            yield _BAD, Malformed("chunk record", f"{end - i} stray bytes at the chunk's end")
            return
        op, ln = unpack(data, i)
        j = i + 9 + ln
        if j > end:
            yield _BAD, Malformed("chunk record", f"record 0x{op:02x} of {ln} bytes runs past the end of its chunk")
            return
        if op == _MESSAGE or op == _CHANNEL or op == _SCHEMA:
            yield op, data[i + 9 : j]
        else:
            yield _BAD, Malformed("chunk record", f"opcode 0x{op:02x} may not be inside a chunk")
        i = j


def _chunk_records(body: bytes, budget: int = MAX_CHUNK_BYTES) -> tuple[list[tuple[int, bytes]], list[Malformed]]:
    """The records of a chunk as a list, and those that did not fit (see :func:`_iter_chunk`)."""
    good, bad = [], []
    for op, rec in _iter_chunk(_chunk_data(body, budget)):
        (bad if op == _BAD else good).append(rec if op == _BAD else (op, rec))
    return good, bad


_DERIVED = object()  # the decoder of a derived channel: its messages are skipped


@dataclass(frozen=True)
class _SchemaInfo:
    name: str
    encoding: str


class _Taps:
    """The decoder of a ``tap`` channel (msgpack): the jammer's batches as the recorder's spool
    keeps them while a run is on (recorder/process.py), read as the messages they carry, each
    on its own topic at the jammer's clock, as the recorder writes them into the record."""

    def __init__(self, topic: str, log: McapLog) -> None:
        self.prefix = topic[: -len("tap/jammer")]
        self.log = log
        self.seq: dict[str, int] = {}

    def expand(self, data: bytes) -> list[LoggedMessage]:
        rec = wire.safe_decode(bytes(data), key=self.prefix + "tap/jammer")
        if type(rec) is not wire.Tap:
            self.log.undecodable += 1
            return []
        out, seqs, prefix = [], self.seq, self.prefix
        for suffix, t, item in rec.items:
            topic = prefix + suffix
            seq = seqs[topic] = seqs.get(topic, 0) + 1
            pt = stamp_of(item)
            out.append(LoggedMessage(topic, t, t if pt is None else pt, seq, item))
        return out


def _decoder(ch: Channel, schemas: Mapping[int, Schema], log: McapLog) -> Any:
    """How a channel's messages turn back into wire bytes: None (msgpack: as they are), a
    function (json: :func:`transcode.to_msgpack` for the kind, or the raw schema's base64), or
    ``_DERIVED`` (foxglove.Log: written beside the messages it tells of, not read back)."""
    if ch.id not in log._channel_ids:  # a clean file repeats its channels in the summary
        log._channel_ids.add(ch.id)
        log.encodings[ch.message_encoding] = log.encodings.get(ch.message_encoding, 0) + 1
    if ch.message_encoding != transcode.JSON_ENCODING:
        return _Taps(ch.topic, log) if transcode.kind_of_topic(ch.topic) == "tap" and ch.topic.endswith("/tap/jammer") \
            else None
    sc = schemas.get(ch.schema_id)
    name = sc.name if sc is not None else ""
    if name == transcode.LOG_SCHEMA:
        return _DERIVED
    if name == transcode.RAW_SCHEMA:
        return transcode.raw_bytes
    kind = name[len("nashnet."):] if name.startswith("nashnet.") else transcode.kind_of_topic(ch.topic)
    to_msgpack = transcode.to_msgpack
    return lambda js: to_msgpack(kind, js)


class McapLogReader:
    """Reads a nashnet MCAP, clean or truncated (see the module docstring)."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = os.fspath(path)

    def summary(self):
        """python-mcap's Summary of a cleanly closed file, or None (truncated / no footer)."""
        try:
            with open(self.path, "rb") as f:
                return SeekingReader(f).get_summary()
        except Exception:
            return None

    def read(self, keep_messages: bool = True, on_message=None) -> McapLog:
        """Read everything; ``on_message(LoggedMessage)`` is called for each message in file order.

        Every record is parsed strictly and bounded: one that does not parse is skipped and
        counted in ``log.malformed`` (by kind, with its first reasons in ``log.skipped``); a chunk
        that is damaged or would inflate past the bounds (MAX_CHUNK_BYTES, MAX_RATIO) is
        skipped whole and counted in ``bad_chunks``. No byte string raises here."""
        log = McapLog(path=self.path, file_size=os.path.getsize(self.path))
        summary = self.summary()
        if summary is not None and summary.statistics is not None:
            log.summary_messages = summary.statistics.message_count
        schemas: dict[int, _SchemaInfo] = {}
        channels: dict[int, str] = {}
        decoders: dict[int, Any] = {}  # channel id -> bytes on disk to wire bytes (None: as they are)
        defined: dict[int, tuple] = {}  # channel id -> its record's fields: a redefinition must be the same
        msgs = log.messages
        footer = False
        compressed = inflated = 0  # chunk bytes read and what they decompressed to (the bomb budget)

        def bad(m: Malformed) -> None:
            log.malformed[m.kind] = log.malformed.get(m.kind, 0) + 1
            if len(log.skipped) < 10:
                log.skipped.append(f"{m.kind} at byte {pos[0]}: {m.reason}")

        def message(rbody) -> None:
            if len(rbody) < 22:
                raise Malformed("message record", f"{len(rbody)} bytes, shorter than its 22-byte header")
            cid, seq, lt, pt = _MSG_HEAD.unpack_from(rbody)
            topic = channels.get(cid)
            if topic is None:
                log.orphan_messages += 1
                return
            dec = decoders.get(cid)
            if dec is None:
                data = bytes(rbody[22:])
            elif dec is _DERIVED:
                log.derived_messages += 1
                return
            elif type(dec) is _Taps:
                for m in dec.expand(bytes(rbody[22:])):
                    if keep_messages:
                        msgs.append(m)
                    if on_message is not None:
                        on_message(m)
                return
            else:
                try:
                    data = dec(bytes(rbody[22:]))
                except Exception:
                    log.undecodable += 1
                    return
                if not isinstance(data, bytes):
                    log.undecodable += 1
                    return
            m = LoggedMessage(topic, lt, pt, seq, data)
            if keep_messages:
                msgs.append(m)
            if on_message is not None:
                on_message(m)

        def channel(rbody) -> None:
            cid, sid, topic, enc = _parse_channel(rbody)
            old = defined.get(cid)
            if old is not None:
                if old != (sid, topic, enc):
                    raise Malformed("channel record", f"redefines channel {cid} ({old[1][:60]!r} as {topic[:60]!r})")
                return
            defined[cid] = (sid, topic, enc)
            channels[cid] = topic
            decoders[cid] = _decoder(Channel(id=cid, topic=topic, message_encoding=enc, metadata={}, schema_id=sid),
                                     schemas, log)

        def schema(rbody) -> None:
            sid, name, enc = _parse_schema(rbody)
            if sid not in schemas:
                schemas[sid] = _SchemaInfo(name, enc)
                log.schemas[name] = enc

        inner_ops = {_MESSAGE: message, _CHANNEL: channel, _SCHEMA: schema}
        unpack_head, append_msg = _MSG_HEAD.unpack_from, msgs.append
        pos = [8]
        for op, body, at in self._records(log):
            pos[0] = at
            if op == Opcode.CHUNK:
                budget = min(MAX_CHUNK_BYTES, BOMB_FLOOR + MAX_RATIO * (compressed + len(body)) - inflated)
                compressed += len(body)
                try:
                    data = _chunk_data(body, budget)
                except ChunkRefused as e:  # corrupt chunk (CRC, decompression, bounds): skip it, keep going
                    log.bad_chunks += 1
                    log.error = f"bad chunk: {e}"
                    if len(log.chunk_errors) < 10:
                        log.chunk_errors.append(f"chunk at byte {at}: {e}")
                    continue
                except Exception as e:  # pragma: no cover - every case is meant to be ChunkRefused
                    log.bad_chunks += 1
                    log.error = f"bad chunk: {e!r}"
                    if len(log.chunk_errors) < 10:
                        log.chunk_errors.append(f"chunk at byte {at}: {e!r}")
                    continue
                inflated += len(data)
                log.chunks += 1
                n_bad = 0
                for rop, rbody in _iter_chunk(data):
                    if rop == _MESSAGE and len(rbody) >= 22:  # the hot path: message() inlined
                        cid, seq, lt, pt = unpack_head(rbody)
                        topic = channels.get(cid)
                        if topic is None:
                            log.orphan_messages += 1
                            continue
                        dec = decoders.get(cid)
                        if dec is None:
                            data_ = rbody[22:]
                        elif dec is _DERIVED:
                            log.derived_messages += 1
                            continue
                        elif type(dec) is _Taps:
                            for m in dec.expand(rbody[22:]):
                                if keep_messages:
                                    append_msg(m)
                                if on_message is not None:
                                    on_message(m)
                            continue
                        else:
                            try:
                                data_ = dec(rbody[22:])
                            except Exception:
                                log.undecodable += 1
                                continue
                            if type(data_) is not bytes:
                                log.undecodable += 1
                                continue
                        m = LoggedMessage(topic, lt, pt, seq, data_)
                        if keep_messages:
                            append_msg(m)
                        if on_message is not None:
                            on_message(m)
                        continue
                    try:
                        if rop == _BAD:
                            raise rbody
                        inner_ops[rop](rbody)
                    except Malformed as m:
                        bad(m)
                        n_bad += 1
                    except Exception as e:  # pragma: no cover - a parse the checks above did not foresee
                        bad(Malformed(f"record 0x{rop:02x}", repr(e)[:200]))
                        n_bad += 1
                    if n_bad > MAX_MALFORMED_PER_CHUNK:  # garbage, not records: no need to parse it all
                        bad(Malformed("chunk record", f"more than {MAX_MALFORMED_PER_CHUNK} malformed records: "
                                                      "the rest of the chunk skipped"))
                        break
                del data
                continue
            try:
                if op in inner_ops:
                    inner_ops[op](body)
                elif op == Opcode.METADATA:
                    name, rec = _parse_metadata(body)
                    log.metadata[name] = rec
                elif op == Opcode.ATTACHMENT:
                    log.attachments.append(_parse_attachment(body))
                elif op == Opcode.FOOTER:
                    footer = True
            except Malformed as m:
                bad(m)
            except Exception as e:
                kind = {Opcode.METADATA: "metadata record", Opcode.ATTACHMENT: "attachment record"}.get(op, f"record 0x{op:02x}")
                bad(Malformed(kind, f"does not parse ({type(e).__name__})"))
        log.closed_cleanly = footer and summary is not None
        _sanitize_metadata(log)
        if log.closed_cleanly and log.summary_messages is not None and keep_messages:
            if log.summary_messages != len(msgs) + log.orphan_messages + log.derived_messages + log.undecodable:
                log.error = f"read {len(msgs)} messages, summary says {log.summary_messages}"
        return log

    def _records(self, log: McapLog) -> Iterator[tuple[int, bytes, int]]:
        """Top-level records of the file, in order, each complete, with the byte offset of each;
        stops at the first incomplete one."""
        size = log.file_size
        with open(self.path, "rb") as f:
            magic = f.read(8)
            if magic != MCAP_MAGIC:
                log.error = "not an MCAP file (bad magic)"
                return
            pos = 8
            log.recovered_bytes = pos
            read = f.read
            unpack = struct.unpack
            while True:
                hdr = read(9)
                if len(hdr) < 9:
                    if log.error is None:
                        log.error = "truncated: file ends without a footer" if hdr or pos == size else "truncated"
                    return
                op, length = unpack("<BQ", hdr)
                if pos + 9 + length > size:
                    log.error = f"truncated: record 0x{op:02x} at byte {pos} needs {length} bytes, {size - pos - 9} left"
                    return
                body = read(length)
                at = pos
                pos += 9 + length
                log.recovered_bytes = pos
                yield op, body, at
                if op == Opcode.FOOTER:
                    if read(8) == MCAP_MAGIC:
                        log.recovered_bytes = pos + 8
                    else:
                        log.error = "footer not followed by magic"
                    return


MAX_METADATA_VALUE = 4 << 20  # bytes: the scenario's text is the largest, a few kB
MAX_PLAYERS = 1000  # as nashnet.core.scenario.MAX_PLAYERS


def _sanitize_metadata(log: McapLog) -> None:
    """Metadata is input like any other: a crafted ``graph.n`` (1e9, -5) or a huge value would
    make replay build a layout for a billion players, or fail. Such fields are dropped, named
    in ``dropped_metadata``, and replay infers what it needs from the messages instead."""
    for name, rec in list(log.metadata.items()):
        for k, v in list(rec.items()):
            if not isinstance(v, str) or len(v) > MAX_METADATA_VALUE:
                del rec[k]
                log.dropped_metadata.append(f"{name}.{k}: larger than {MAX_METADATA_VALUE} bytes")
    g = log.metadata.get("graph", {})
    if "n" in g:
        try:
            n = int(g["n"])
            ok = 1 <= n <= MAX_PLAYERS
        except ValueError:
            ok = False
        if not ok:
            log.dropped_metadata.append(f"graph.n: {g.pop('n')[:40]!r} is not a player count in 1..{MAX_PLAYERS}")
    if "edges" in g:
        try:
            edges = json.loads(g["edges"])
            ok = (isinstance(edges, list) and len(edges) <= MAX_PLAYERS ** 2 and
                  all(isinstance(e, list) and len(e) == 2 and all(type(v) is int and 1 <= v <= MAX_PLAYERS for v in e)
                      for e in edges))
        except ValueError:
            ok = False
        if not ok:
            g.pop("edges")
            log.dropped_metadata.append(f"graph.edges: not a list of [i, j] with players in 1..{MAX_PLAYERS}")


# games whose scenario table is numbers only: replay may rebuild them from a file's scenario.
# "python" imports the module the file names: replay never runs code a file asks it to.
NE_GAMES = ("energy", "cournot", "linear")
NE_RTOL = 1e-9  # the recorder writes the solver's floats as JSON (exact); this allows another numpy


def scenario_of(log: McapLog) -> tuple[Any, str | None]:
    """(Scenario, None) rebuilt from the scenario text the file carries, or (None, why not)."""
    text = log.metadata.get("scenario", {}).get("toml")
    if not text:
        return None, "the file carries no scenario"
    import tomllib

    try:
        d = tomllib.loads(text)
    except Exception:
        try:
            d = json.loads(text)
        except Exception:
            return None, "the file's scenario is neither TOML nor JSON"
    if not isinstance(d, dict):
        return None, "the file's scenario is not a table"
    game = d.get("game", {})
    kind = game.get("kind", "energy") if isinstance(game, dict) else None
    if kind not in NE_GAMES:
        return None, f"the file's scenario has game kind {str(kind)[:40]!r} (replay rebuilds only {', '.join(NE_GAMES)})"
    from nashnet.core import scenario as scn

    try:
        return scn.from_dict(d), None
    except Exception as e:  # ScenarioError, and anything a crafted table may still raise
        return None, f"the file's scenario does not load: {str(e)[:200]}"


def verify_metadata(log: McapLog, counts: Mapping[str, int]) -> tuple[list[str], list[str], Any, Any]:
    """The metadata against what it describes: (problems, notes, NE, scenario).

    problems: the ``counts`` record against the messages read (both ways); ``ne`` against the
    NE solved anew from the file's scenario; ``graph.n`` against the scenario's N and against
    the players whose estimates the file holds; ``graph.edges`` and ``algorithm`` (kind, step)
    against the scenario. notes: what could not be checked, and why. NE: the one replay should
    use: the scenario's when it rebuilds, else the metadata's (or None). scenario: the file's,
    rebuilt, or None.
    """
    import numpy as np

    problems: list[str] = []
    notes: list[str] = []
    written = log.metadata.get(COUNTS_METADATA)
    if written is not None:
        for t, n in sorted(written.items()):
            if not _digits(n) or int(n) != counts.get(t, 0):
                problems.append(f"{t}: the recorder wrote {n[:20]!r}, the file holds {counts.get(t, 0)}")
        extra = sorted(t for t in counts if t not in written)
        if extra:
            problems.append(f"{len(extra)} topic(s) hold messages the recorder's counts do not list: "
                            + ", ".join(t[:80] for t in extra[:5]))
    elif log.closed_cleanly:
        notes.append("no counts record: the per-topic counts are not checked")
    ne_md = None
    raw = log.metadata.get("ne", {}).get("x")
    if raw is not None:
        try:
            ne_md = np.asarray(json.loads(raw), dtype=np.float64).ravel()
            if not ne_md.size or not np.all(np.isfinite(ne_md)):
                raise ValueError
        except Exception:
            problems.append("ne.x: not a list of finite numbers (ignored)")
            ne_md = None
    sc, why = scenario_of(log)
    ne = ne_md
    if sc is None:
        if ne_md is not None:
            notes.append(f"ne not checked: {why}")
    else:
        try:
            ne_sc = np.asarray(sc.x_star, dtype=np.float64).ravel()
        except Exception as e:
            ne_sc = None
            notes.append(f"ne not checked: the NE of the file's scenario does not solve: {str(e)[:200]}")
        if ne_sc is not None:
            ne = ne_sc
            if ne_md is None:
                notes.append("no ne record: the NE is the one solved from the file's scenario")
            elif ne_md.shape != ne_sc.shape or not np.allclose(ne_md, ne_sc, rtol=NE_RTOL, atol=0.0):
                problems.append(f"ne: the metadata says {_vec_text(ne_md)}, the file's scenario solves to "
                                f"{_vec_text(ne_sc)} (replay uses the scenario's)")
        n_md = log.metadata.get("graph", {}).get("n")
        if n_md is not None and _digits(n_md.strip()) and int(n_md) != sc.N:
            problems.append(f"graph.n: the metadata says {int(n_md)}, the file's scenario has {sc.N} players")
        e_md = log.metadata.get("graph", {}).get("edges")
        if e_md is not None:  # _sanitize_metadata kept it: a list of [i, j]
            got, want = {tuple(e) for e in json.loads(e_md)}, {(int(i), int(j)) for i, j in sc.edge_index()}
            if got != want:
                problems.append(f"graph.edges: the metadata's {len(got)} edges are not the file's scenario's "
                                f"{len(want)} (differing: {sorted(got ^ want)[:4]})")
        alg = log.metadata.get("algorithm", {})
        if "kind" in alg and alg["kind"] != sc.law.kind:
            problems.append(f"algorithm.kind: the metadata says {alg['kind'][:40]!r}, the file's scenario "
                            f"{sc.law.kind!r}")
        if "step" in alg:
            try:
                ok = float(json.loads(alg["step"])) == sc.law.h
            except Exception:
                ok = False
            if not ok:
                problems.append(f"algorithm.step: the metadata says {alg['step'][:40]!r}, the file's scenario "
                                f"{sc.law.h:g}")
    n = sc.N if sc is not None else None
    if n is None:
        g = log.metadata.get("graph", {}).get("n")
        n = int(g) if g is not None and _digits(g.strip()) else None
    if n is not None:
        seen = sorted({int(t.rsplit("/", 1)[1]) for t in counts if "/out/" in t and _digits(t.rsplit("/", 1)[1])})
        beyond = [j for j in seen if not 1 <= j <= n]
        if beyond:
            problems.append(f"estimates from player(s) {', '.join(map(str, beyond[:10]))}, in a run of {n} players")
    return problems, notes, ne, sc


def _vec_text(v) -> str:
    s = ", ".join(f"{x:.6g}" for x in v[:6])
    return f"[{s}{', ...' if len(v) > 6 else ''}]"


def read_log(path: str | os.PathLike) -> McapLog:
    """Every message, metadata record and attachment of a nashnet MCAP, clean or truncated."""
    return McapLogReader(path).read()


def _span(first: int | None, last: int | None) -> dict[str, Any]:
    if first is None or last is None:
        return {"first_log_time": None, "last_log_time": None, "duration_s": 0.0}
    return {"first_log_time": first, "last_log_time": last, "duration_s": (last - first) / 1e9}


def check(path: str | os.PathLike) -> dict[str, Any]:
    """What is in an MCAP log: channels and per-channel counts, whether it was closed cleanly,
    recovered bytes against the file size, and the time span of the messages."""
    reader = McapLogReader(path)
    size = os.path.getsize(reader.path)
    out: dict[str, Any] = {"path": reader.path, "file_size": size}
    # every chunk is read and its CRC checked, clean file or not: a footer and a summary say
    # nothing about whether the chunks before them are intact
    first: list[int | None] = [None]
    last: list[int | None] = [None]
    counts: dict[str, int] = {}

    def on_message(m: LoggedMessage) -> None:
        counts[m[0]] = counts.get(m[0], 0) + 1
        lt = m[1]
        if first[0] is None or lt < first[0]:
            first[0] = lt
        if last[0] is None or lt > last[0]:
            last[0] = lt

    log = reader.read(keep_messages=False, on_message=on_message)
    problems = [f"{log.bad_chunks} chunk(s) failed their CRC, would not decompress or were refused: their messages "
                "are lost"] if log.bad_chunks else []
    problems += log.chunk_errors
    for kind, n in sorted(log.malformed.items()):
        problems.append(f"skipped {n} malformed {kind}(s)")
    problems += [f"  skipped {s}" for s in log.skipped]
    if log.orphan_messages:
        problems.append(f"skipped {log.orphan_messages} message(s) on channels never defined")
    if log.undecodable:
        problems.append(f"{log.undecodable} message(s) on json channels did not decode")
    summary = reader.summary() if log.closed_cleanly else None
    if summary is not None and summary.statistics is not None:
        derived = {sid for sid, sc in summary.schemas.items() if sc.name == transcode.LOG_SCHEMA}
        chans = {cid: ch.topic for cid, ch in summary.channels.items() if ch.schema_id not in derived}
        said: dict[str, int] = {}
        for cid, n in summary.statistics.channel_message_counts.items():
            if cid in chans or cid not in summary.channels:
                t = chans.get(cid, f"#{cid}")
                said[t] = said.get(t, 0) + n
        problems += [f"{t}: the summary says {n}, the chunks hold {counts.get(t, 0)}"
                     for t, n in sorted(said.items()) if n != counts.get(t, 0)]
    md_problems, notes, _, _ = verify_metadata(log, counts)
    problems += md_problems
    intact = not problems  # nothing lost, every count agrees
    problems += [f"metadata {d} (ignored)" for d in log.dropped_metadata]
    out.update(
        intact=intact,
        problems=problems,
        closed_cleanly=log.closed_cleanly,
        recovered_bytes=log.recovered_bytes,
        lost_bytes=log.lost_bytes,
        messages=sum(counts.values()),
        channels=dict(sorted(counts.items())),
        chunks=log.chunks,
        bad_chunks=log.bad_chunks,
        metadata=sorted(log.metadata),
        notes=notes,
        malformed=dict(sorted(log.malformed.items())),
        encodings=dict(sorted(log.encodings.items())),
        derived_messages=log.derived_messages,
        attachments=[a.name for a in log.attachments],
        error=log.error,
        **_span(first[0], last[0]),
    )
    return out


def format_check(info: Mapping[str, Any]) -> str:
    """A readable summary of :func:`check`'s result."""
    lines = [f"{info['path']}: {'closed cleanly' if info['closed_cleanly'] else 'NOT closed cleanly (truncated)'}"]
    pct = 100.0 * info["recovered_bytes"] / info["file_size"] if info["file_size"] else 0.0
    lines.append(
        f"  {info['messages']} messages on {len(info['channels'])} channels in {info['chunks']} chunks, "
        f"span {info['duration_s']:.3f} s; read {info['recovered_bytes']} of {info['file_size']} bytes ({pct:.1f}%)"
    )
    for p in info.get("problems", []):
        lines.append(f"  PROBLEM: {p}" if not p.startswith("  ") else f"    {p.strip()}")
    for p in info.get("notes", []):
        lines.append(f"  note: {p}")
    if info.get("error") and not info["closed_cleanly"]:
        lines.append(f"  stopped: {info['error']}")
    lines.append(f"  metadata: {', '.join(info['metadata']) or '-'}; attachments: {', '.join(info['attachments']) or '-'}")
    if info.get("encodings"):
        lines.append("  message encoding: " + ", ".join(f"{e} ({n} channels)" for e, n in info["encodings"].items())
                     + (f"; {info['derived_messages']} foxglove.Log lines beside them" if info.get("derived_messages") else ""))
    width = max((len(t) for t in info["channels"]), default=0)
    for topic, n in info["channels"].items():
        lines.append(f"  {topic:<{width}}  {n}")
    return "\n".join(lines)


__all__ += ["format_check", "McapError"]
