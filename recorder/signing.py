"""Tamper-evident records: the recorder signs what it wrote; ``replay --check`` verifies it.

At close, before the summary, the recorder (:meth:`McapLogWriter.close` with ``signer``) writes
one metadata record, ``signature``, holding

* ``doc``: a JSON document: the run id, the signing time, the byte offset where this record
  starts (``end``), the per-topic message counts and their total, and the SHA-256 of every
  top-level record before it (``records``: [offset, opcode, sha256]), so every chunk's
  compressed bytes, every message index, the metadata (``counts`` among it) and the attachments;
* ``sig``: base64 of the ECDSA/SHA-256 signature of ``doc`` with the recorder's own key (its
  run certificate, nashnet.runtime.credentials);
* ``cert`` and ``ca``: the recorder's certificate and the run's CA certificate (public).

:func:`verify` checks that the certificate chains to that CA (at the signing time: run
certificates live 30 days) and names the recorder, that ``doc`` is what the key signed, that
every record before the signature is the one signed, that nothing but the summary comes after
it, and that the messages read add up to the signed counts. The CA in the file is the file's
word: its SHA-256 fingerprint is printed, and ``--ca FILE`` (the run's ``credentials/*.json`` or
a CA PEM) pins it. A file from ``--insecure`` (no credentials) has no signature, and says so.

Signing and verifying use the ``openssl`` command (as the run's credentials are made with it),
so no Python crypto library is needed.
"""
from __future__ import annotations

import base64
import hashlib
import json
import os
import re
import shutil
import subprocess
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

SIGNATURE_METADATA = "signature"
VERSION = 1
ROLE_CN = "recorder"
# what may follow the signature: the data section's end and the summary (derived, checked
# against the chunks by --check), never a record that carries data
AFTER_SIGNATURE = {0x0F: "data end", 0x03: "schema", 0x04: "channel", 0x0B: "statistics", 0x08: "chunk index",
                   0x0A: "attachment index", 0x0D: "metadata index", 0x0E: "summary offset", 0x02: "footer"}
OPNAMES = {0x01: "header", 0x05: "message", 0x06: "chunk", 0x07: "message index", 0x09: "attachment",
           0x0C: "metadata", **AFTER_SIGNATURE}
MAX_LISTED = 8  # mismatches named one by one; the rest counted


class SigningError(RuntimeError):
    pass


def _openssl(args: list[str], data: bytes | None = None, cwd: str | None = None) -> subprocess.CompletedProcess:
    exe = shutil.which("openssl")
    if exe is None:
        raise SigningError("openssl: not found on PATH (apt-get install openssl)")
    return subprocess.run([exe, *args], input=data, capture_output=True, cwd=cwd, timeout=60)


def record_digests(path: str | os.PathLike, end: int) -> list[list]:
    """[offset, opcode, sha256 hex] of every top-level record between the magic and ``end``."""
    out: list[list] = []
    with open(path, "rb") as f:
        f.seek(8)
        pos = 8
        while pos < end:
            hdr = f.read(9)
            if len(hdr) < 9:
                break
            op, n = hdr[0], int.from_bytes(hdr[1:], "little")
            if pos + 9 + n > end:
                break
            h = hashlib.sha256(hdr)
            left = n
            while left:
                b = f.read(min(left, 1 << 22))
                if not b:
                    break
                h.update(b)
                left -= len(b)
            out.append([pos, op, h.hexdigest()])
            pos += 9 + n
    return out


def signature_record(path: str | os.PathLike, end: int, counts: Mapping[str, int], run: str | None,
                     cert: str, key: str, ca: str) -> dict[str, str]:
    """The ``signature`` metadata record for the file at ``path`` whose records end at ``end``."""
    doc = {"v": VERSION, "run": run, "time": int(time.time()), "end": end,
           "counts": {str(k): int(v) for k, v in sorted(counts.items())}, "messages": int(sum(counts.values())),
           "records": record_digests(path, end)}
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"))
    with tempfile.TemporaryDirectory(prefix="nashnet-sign-") as tmp:
        os.chmod(tmp, 0o700)
        kp = Path(tmp) / "key.pem"
        fd = os.open(kp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as fh:
            fh.write(key)
        r = _openssl(["dgst", "-sha256", "-sign", str(kp)], text.encode())
    if r.returncode != 0 or not r.stdout:
        raise SigningError(f"openssl dgst -sign: {r.stderr.decode(errors='replace').strip()[-200:]}")
    return {"doc": text, "sig": base64.b64encode(r.stdout).decode(), "cert": cert, "ca": ca}


def _pem_der(pem: str) -> bytes | None:
    m = re.search(r"-----BEGIN CERTIFICATE-----(.*?)-----END CERTIFICATE-----", pem, re.S)
    if not m:
        return None
    try:
        return base64.b64decode("".join(m.group(1).split()), validate=True)
    except ValueError:
        return None


def fingerprint(pem: str) -> str | None:
    """SHA-256 fingerprint of a PEM certificate, as openssl prints it (AB:CD:...)."""
    der = _pem_der(pem)
    return None if der is None else ":".join(f"{b:02X}" for b in hashlib.sha256(der).digest())


def ca_of(path: str | os.PathLike) -> str:
    """The CA certificate PEM in a run's credentials file (``credentials/<role>.json``) or a PEM file."""
    p = Path(path)
    try:
        raw = p.read_bytes()[: 1 << 20].decode("utf-8", errors="replace")
    except OSError as e:
        raise ValueError(f"--ca {p}: cannot read it ({e.strerror}): give the run's credentials/<role>.json "
                         "or its CA PEM") from None
    try:
        doc = json.loads(raw)
    except ValueError:
        doc = None
    pem = doc.get("ca") if isinstance(doc, dict) else raw
    if not isinstance(pem, str) or fingerprint(pem) is None:
        raise ValueError(f"--ca {p}: no CA certificate in it: give the run's credentials/<role>.json or its CA PEM")
    return pem


@dataclass
class Verdict:
    """What :func:`verify` found: ``status`` signed | unsigned | invalid."""

    status: str
    run: str | None = None
    problems: list[str] = field(default_factory=list)
    ca_fingerprint: str | None = None
    signed_at: int | None = None
    records: int = 0
    closed_cleanly: bool = True

    @property
    def ok(self) -> bool:
        return self.status == "signed"

    def line(self) -> str:
        if self.status == "unsigned" and not self.closed_cleanly:
            return ("UNSIGNED: the file was not closed (the recorder signs at close): nothing shows who "
                    "wrote it")
        if self.status == "unsigned":
            return ("UNSIGNED: no signature record: the recorder had no credentials (an --insecure run, or one "
                    "from before signing); nothing shows who wrote this file")
        if self.status == "signed":
            return (f"signed by the recorder of run {self.run} ({self.records} records, CA sha256 "
                    f"{self.ca_fingerprint})")
        return "SIGNATURE DOES NOT MATCH: " + "; ".join(self.problems)

    def as_dict(self) -> dict[str, Any]:
        return {"status": self.status, "run": self.run, "problems": list(self.problems),
                "ca_sha256": self.ca_fingerprint, "signed_at": self.signed_at, "records": self.records,
                "line": self.line()}


def _cn(subject: str) -> str | None:
    m = re.search(r"CN\s*=\s*([^,/\n]+)", subject)
    return m.group(1).strip() if m else None


def verify(path: str | os.PathLike, counts: Mapping[str, int] | None = None, *, ca_pem: str | None = None,
           closed_cleanly: bool = True) -> Verdict:
    """Check the signature record of the MCAP at ``path`` (see the module docstring). ``counts``:
    the messages per topic as read (``check``'s channels); ``ca_pem``: the run's CA to pin."""
    from .mcap_log import Malformed, McapLog, McapLogReader, _parse_metadata

    path = os.fspath(path)
    log = McapLog(path=path, file_size=os.path.getsize(path))
    sig_at, rec, extra, after = None, None, 0, []
    for op, body, at in McapLogReader(path)._records(log):
        if sig_at is None:
            if op == 0x0C:
                try:
                    name, md = _parse_metadata(body)
                except Malformed:
                    continue
                if name == SIGNATURE_METADATA:
                    sig_at, rec = at, md
        else:
            if op == 0x0C:
                try:
                    if _parse_metadata(body)[0] == SIGNATURE_METADATA:
                        extra += 1
                        continue
                except Malformed:
                    pass
            if op not in AFTER_SIGNATURE:
                after.append(f"a {OPNAMES.get(op, f'0x{op:02x}')} record at byte {at} comes after the signature "
                             "(not signed)")
    if rec is None:
        return Verdict("unsigned", closed_cleanly=closed_cleanly)
    v = Verdict("invalid")
    v.problems += after
    if extra:
        v.problems.append(f"{extra} more signature record(s) after the first")
    try:
        doc = json.loads(rec.get("doc", ""))
        if not isinstance(doc, dict) or doc.get("v") != VERSION or not isinstance(doc.get("records"), list):
            raise ValueError
        sig = base64.b64decode(rec.get("sig", ""), validate=True)
    except ValueError:
        v.problems.insert(0, "the signature record is not one the recorder writes (doc, sig)")
        return v
    v.run = doc.get("run") if isinstance(doc.get("run"), str) else None
    v.signed_at = doc.get("time") if type(doc.get("time")) is int else None
    cert, ca = rec.get("cert", ""), rec.get("ca", "")
    v.ca_fingerprint = fingerprint(ca)
    if v.ca_fingerprint is None or fingerprint(cert) is None:
        v.problems.insert(0, "the signature record has no certificate or no CA certificate")
        return v
    if ca_pem is not None and fingerprint(ca_pem) != v.ca_fingerprint:
        v.problems.append(f"the file's CA (sha256 {v.ca_fingerprint}) is not the run's given with --ca "
                          f"(sha256 {fingerprint(ca_pem)})")
    # the certificate, the CA and the signature: openssl
    with tempfile.TemporaryDirectory(prefix="nashnet-verify-") as tmp:
        t = Path(tmp)
        (t / "ca.pem").write_text(ca)
        (t / "cert.pem").write_text(cert)
        (t / "doc.json").write_text(rec["doc"])
        (t / "sig.bin").write_bytes(sig)
        at = ["-attime", str(v.signed_at)] if v.signed_at else []
        r = _openssl(["verify", *at, "-CAfile", "ca.pem", "cert.pem"], cwd=tmp)
        if r.returncode != 0:
            err = (r.stdout + r.stderr).decode(errors="replace").strip().splitlines()
            v.problems.append(f"the certificate does not chain to the file's CA ({(err[-1] if err else '?')[:160]})")
        s = _openssl(["x509", "-in", "cert.pem", "-noout", "-subject"], cwd=tmp)
        cn = _cn(s.stdout.decode(errors="replace"))
        if cn != ROLE_CN:
            v.problems.append(f"the certificate is {cn or 'nobody'}'s, not the recorder's")
        k = _openssl(["x509", "-in", "cert.pem", "-pubkey", "-noout", "-out", "pub.pem"], cwd=tmp)
        d = _openssl(["dgst", "-sha256", "-verify", "pub.pem", "-signature", "sig.bin", "doc.json"], cwd=tmp)
        if k.returncode != 0 or d.returncode != 0:
            v.problems.append("the signature is not the certificate's over the signed document")
    # the records before the signature, one by one
    end = doc.get("end")
    if end != sig_at:
        v.problems.append(f"the signature was written at byte {end}, it is now at byte {sig_at}: "
                          "records were inserted or removed before it")
    signed = {r[0]: r for r in doc["records"] if isinstance(r, list) and len(r) == 3 and type(r[0]) is int}
    have = record_digests(path, sig_at)
    v.records = len(have)
    bad, missing = [], []
    for off, op, h in have:
        s = signed.pop(off, None)
        name = OPNAMES.get(op, f"0x{op:02x}")
        if s is None:
            bad.append(f"the {name} record at byte {off} was not signed")
        elif s[1] != op or s[2] != h:
            bad.append(f"the {name} record at byte {off} is not the one signed")
    missing = sorted(signed)
    if missing:
        bad.append(f"{len(missing)} signed record(s) are gone (first at byte {missing[0]})")
    # the counts: what the recorder counted against what the file holds (first: they say most)
    sc = doc.get("counts") if isinstance(doc.get("counts"), dict) else {}
    if counts is not None:
        v.problems += [f"{t}: signed {sc.get(t, 0)}, the file holds {counts.get(t, 0)}"
                       for t in sorted(set(sc) | set(counts)) if sc.get(t, 0) != counts.get(t, 0)]
    v.problems += bad[:MAX_LISTED]
    if len(bad) > MAX_LISTED:
        v.problems.append(f"and {len(bad) - MAX_LISTED} more records differ from the signed ones")
    if not v.problems:
        v.status = "signed"
    return v
