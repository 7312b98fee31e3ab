"""``nashnet export FILE.mcap --encoding json|msgpack [-o OUT]``: an MCAP log in the other encoding.

Every message is read back to its wire bytes (:class:`mcap_log.McapLogReader`: clean or
truncated files, either encoding) and written again by :class:`mcap_log.McapLogWriter` in the
encoding asked for, with its topic, log time, publish time and per-channel order; the metadata
records (but the ``counts`` record, which the writer writes anew from what it wrote) and the
attachments are copied. So a file from before issue 22 (msgpack) becomes one Foxglove and
Lichtblick decode, and ``--encoding msgpack`` gives the old format back, byte for byte in its
messages.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

from nashnet.cli.output import json_stdout

from .mcap_log import COUNTS_METADATA, ENCODINGS, McapLog, McapLogReader, McapLogWriter, stamp_of

__all__ = ["export", "convert", "ExportResult", "add_export_args", "export_main"]


@dataclass
class ExportResult:
    source: str
    out: str
    encoding: str
    source_encodings: dict[str, int]  # message encoding -> channels, in the source
    messages: int
    raw_messages: int  # messages written on nashnet.raw channels (json: not a well-formed record)
    source_closed_cleanly: bool
    source_error: str | None
    skipped: dict[str, int]  # what the source held that could not be carried over, by kind (empty: nothing)
    file_size: int
    seconds: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def default_out(path: str, encoding: str) -> str:
    stem = os.path.splitext(path)[0]
    for enc in ENCODINGS:
        if stem.endswith("." + enc):
            stem = stem[: -len(enc) - 1]
    return f"{stem}.{encoding}.mcap"


def convert(src: str, out: str, encoding: str, *, signer: Any = None,
            metadata: Mapping[str, Mapping[str, str]] | None = None,
            attachments: Sequence[Any] | None = None) -> tuple[McapLog, McapLogWriter, int]:
    """Stream ``src``'s messages into a new ``out`` in ``encoding``, a batch at a time (a long
    run's record is not held in memory). The metadata records (but ``counts``, which the
    writer writes anew) and the attachments are ``src``'s, or the ones given; ``signer``: the
    recorder's credentials, to sign ``out`` (recorder/signing.py). Returns the source's log
    (its messages not kept), the closed writer and how many messages had no stamp of their own."""
    w = McapLogWriter(out, metadata or {}, attachments or (), encoding=encoding, flush_interval=3600, signer=signer)
    batch: list = []
    no_stamp = [0]

    def flush() -> None:
        w.write_many(batch)
        batch.clear()

    def on_message(m) -> None:
        # in batches (write_many: the JSON of many messages at once, ~2x faster) while a message's
        # publish time is what write_many gives it (its stamp, else its log time); else one by one
        pt = stamp_of(m[4])
        if pt is None:
            no_stamp[0] += 1
        if m[2] == (m[1] if pt is None else pt):
            batch.append((m[0], m[4], m[1]))
            if len(batch) >= 4096:
                flush()
        else:
            flush()
            w.write(m[0], m[4], m[1], m[2])

    try:
        log = McapLogReader(src).read(keep_messages=False, on_message=on_message)
        flush()
        if log.error and log.recovered_bytes <= 8 and not w.messages:
            raise ValueError(f"{src}: {log.error}")
    except BaseException:
        w.close()
        os.unlink(out)  # nothing half-made is left under the name asked for
        raise
    final = None
    if metadata is None:  # the source's own, after the messages (they are known once it is read)
        final = {name: rec for name, rec in log.metadata.items() if name != COUNTS_METADATA}
        for a in log.attachments:
            w.add_attachment(a)
    w.close(final)
    return log, w, no_stamp[0]


def skipped(log: McapLog) -> dict[str, int]:
    """What a read left out, by kind: malformed records, refused chunks, messages whose channel
    was never defined, JSON that does not give back wire bytes (nothing is dropped silently)."""
    out = {f"malformed {k}": n for k, n in sorted(log.malformed.items())}
    out.update({k: n for k, n in (("bad chunks", log.bad_chunks), ("orphan messages", log.orphan_messages),
                                  ("undecodable messages", log.undecodable)) if n})
    return out


def export(path: str | os.PathLike, encoding: str = "json", out: str | os.PathLike | None = None) -> ExportResult:
    """Write ``path``'s messages, metadata and attachments to ``out`` in ``encoding``."""
    t0 = time.perf_counter()
    path = os.fspath(path)
    if encoding not in ENCODINGS:
        raise ValueError(f"--encoding must be one of {', '.join(ENCODINGS)}, not {encoding!r}")
    out = os.fspath(out) if out is not None else default_out(path, encoding)
    if os.path.exists(out) and os.path.samefile(out, path):
        raise ValueError(f"-o {out} is the input file: name another output file")
    log, w, _ = convert(path, out, encoding)
    return ExportResult(source=path, out=out, encoding=encoding, source_encodings=dict(log.encodings),
                        messages=w.messages, raw_messages=getattr(w, "raw_messages", 0),
                        source_closed_cleanly=log.closed_cleanly,
                        source_error=None if log.closed_cleanly else log.error, skipped=skipped(log),
                        file_size=os.path.getsize(out), seconds=time.perf_counter() - t0)


def add_export_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("mcap", metavar="FILE.mcap", help="a nashnet MCAP log (json or msgpack, clean or truncated)")
    parser.add_argument("--encoding", choices=list(ENCODINGS), default="json",
                        help="json (default: what Foxglove, Lichtblick and MCAP readers decode) or msgpack "
                             "(the wire's bytes, the format before 0.2)")
    parser.add_argument("-o", "--out", metavar="OUT.mcap", help="output file (default: FILE.<encoding>.mcap beside it)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a summary")
    return parser


def export_main(args: argparse.Namespace) -> int:
    try:
        res = export(args.mcap, args.encoding, args.out)
    except (OSError, ValueError) as e:
        msg = str(e) if isinstance(e, ValueError) else f"{getattr(e, 'filename', None) or args.mcap}: {e.strerror or e}"
        if args.json:
            print(json.dumps({"ok": False, "problems": [msg]}), file=json_stdout())
        print(f"nashnet export: error: {msg}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(dict(res.as_dict(), ok=True), sort_keys=True), file=json_stdout())
    else:
        src = ", ".join(f"{n} {e}" for e, n in sorted(res.source_encodings.items())) or "no"
        print(f"{res.source} ({src} channels) -> {res.out}: {res.messages} messages in {res.encoding}, "
              f"{res.file_size} bytes, {res.seconds:.2f} s"
              + (f"; {res.raw_messages} not well-formed, kept as nashnet.raw (base64)" if res.raw_messages else ""))
        if not res.source_closed_cleanly:
            print(f"  the source was not closed cleanly ({res.source_error}): exported what it holds")
        if res.skipped:
            print("  skipped (not in the output): " + ", ".join(f"{n} {k}" for k, n in res.skipped.items()))
    return 0 if res.source_closed_cleanly and not res.skipped else 3


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="nashnet export", description="An MCAP log in another message encoding.")
    add_export_args(parser)
    return export_main(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
