"""``nashnet replay``: MCAP logs to a Rerun recording (viewer, ``--save FILE.rrd`` or ``--connect``).

Rerun's own MCAP import understands protobuf and ROS 2, not msgpack, so replay reads the log
itself (:mod:`nashnet.recorder.mcap_log`: every complete chunk, also of a truncated file),
decodes each message strictly (:mod:`nashnet.core.wire`) and logs in bulk with
``send_columns`` (:mod:`nashnet.display.entities`), with the default layout of
:mod:`nashnet.display.blueprint`. Several files make one recording, each a named run (by
default the algorithm kind from its metadata: ``resilient``, ``baseline``), so that their
relative errors overlay.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import rerun as rr

from nashnet.cli.output import json_stdout

from .blueprint import default_blueprint
from .entities import RunEntities, RunInfo, entity_name, send_run_properties
from .live import open_recording
from nashnet.recorder.mcap_log import MAX_PLAYERS, McapLogReader, check, format_check, verify_metadata

__all__ = ["replay", "ReplayResult", "add_replay_args", "replay_main"]

FLUSH_EVERY = 250_000  # messages between flushes (bounds the buffers of a long log)


@dataclass
class ReplayedRun:
    name: str
    path: str
    run: str | None
    kind: str | None
    closed_cleanly: bool
    file_size: int
    recovered_bytes: int
    messages: int
    chunks: int
    bad_chunks: int
    read_error: str | None
    stats: dict[str, Any] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)  # what was skipped, and metadata that disagrees with the messages

    def as_dict(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d.update(d.pop("stats"))
        d["messages"] = self.messages
        return d


@dataclass
class ReplayResult:
    runs: list[ReplayedRun]
    rrd: str | None
    target: str
    seconds: float
    read_seconds: float

    def as_dict(self) -> dict[str, Any]:
        return {"runs": [r.as_dict() for r in self.runs], "rrd": self.rrd, "target": self.target,
                "seconds": round(self.seconds, 3), "read_seconds": round(self.read_seconds, 3)}


def _names(infos: list[RunInfo], paths: list[str], names: Sequence[str] | None) -> list[str]:
    out: list[str] = []
    for k, (info, path) in enumerate(zip(infos, paths)):
        if names and k < len(names) and names[k]:
            base = names[k]
        else:
            base = info.display_name if len(paths) > 1 else (info.name or info.kind or "run")
        name = entity_name(base)
        if name in out:
            name = entity_name(f"{base}_{os.path.splitext(os.path.basename(path))[0]}")
        while name in out:
            name += "_"
        out.append(name)
    return out


def replay(
    mcap_path: str | os.PathLike | Sequence[str | os.PathLike],
    save: str | os.PathLike | None = None,
    spawn: bool = True,
    *,
    connect: str | None = None,
    names: Sequence[str] | None = None,
    application_id: str = "nashnet",
    recording_id: str | None = None,
    serve: bool = False,
    stdout: bool = False,
) -> ReplayResult:
    """Turn one or more MCAP logs into one Rerun recording.

    save:    write an .rrd file (no viewer); connect: send to a running viewer/server at URL;
    else spawn a viewer if ``spawn`` (it needs a screen), else only compute (nothing is sent).
    names:   run names, one per file (default: the metadata's algorithm kind, else run id).
    """
    t0 = time.perf_counter()
    paths = [os.fspath(mcap_path)] if isinstance(mcap_path, (str, os.PathLike)) else [os.fspath(p) for p in mcap_path]
    if not paths:
        raise ValueError("replay needs at least one MCAP file")
    logs = []
    for p in paths:
        log = McapLogReader(p).read()
        if log.error and log.recovered_bytes <= 8 and not log.messages:
            raise ValueError(f"{p}: {log.error}")
        logs.append(log)
    read_s = time.perf_counter() - t0
    checked = [_run_info(log) for log in logs]
    infos = [c[0] for c in checked]
    run_names = _names(infos, paths, names)
    # N for the layout: from the metadata, else from the first estimate
    for info, log in zip(infos, logs):
        if info.n_players is None:
            info.n_players = _guess_players(log)
    spans = [s for s in (_t_span(log) for log in logs) if s is not None]
    t_range = (min(s[0] for s in spans), max(s[1] for s in spans)) if spans else None
    bp = default_blueprint([(nm, info.n_players or 0) for nm, info in zip(run_names, infos)], t_range=t_range)
    if stdout:
        mode, target = "stdout", None
    elif serve:
        mode, target = "serve", None
    elif save is not None:
        mode, target = "save", os.fspath(save)
    elif connect is not None:
        mode, target = "connect", connect
    elif spawn:
        mode, target = "spawn", None
    else:
        mode, target = "none", None
    rec = open_recording(mode, target, bp, application_id=application_id,
                         recording_id=recording_id or (infos[0].run if len(infos) == 1 else None))
    runs: list[ReplayedRun] = []
    try:
        props = [send_run_properties(rec, name, info) for name, info in zip(run_names, infos)]
        scen = sorted({p["scenario"] for p in props if p.get("scenario")})
        rec.send_recording_name(" ".join(scen + [" vs ".join(run_names)]
                                         + ([infos[0].run] if len(infos) == 1 and infos[0].run else [])))
        for name, info, log, prop, (_, problems) in zip(run_names, infos, logs, props, checked):
            ents = RunEntities(rec, info, name)
            for q in problems:
                ents._event(f"{os.path.basename(log.path)}: {q}", "WARN", 0, 0.0)
            if info.scenario:
                rec.log(f"{ents.p['root']}/scenario", rr.TextDocument(info.scenario, media_type="text/plain"), static=True)
            if not log.closed_cleanly:
                pct = 100.0 * log.recovered_bytes / log.file_size if log.file_size else 0.0
                ents._event(f"{os.path.basename(log.path)} was not closed cleanly: recovered {len(log.messages)} messages "
                            f"from {log.recovered_bytes} of {log.file_size} bytes ({pct:.1f}%); {log.error}", "WARN", 0, 0.0)
            add = ents.add
            count = 0
            for topic, log_time, _pub, _seq, data in log.messages:
                add(topic, data, log_time)
                count += 1
                if count % FLUSH_EVERY == 0:
                    ents.flush()
            stats = ents.finish()
            runs.append(ReplayedRun(name=name, path=log.path, run=info.run, kind=info.kind,
                                    closed_cleanly=log.closed_cleanly, file_size=log.file_size,
                                    recovered_bytes=log.recovered_bytes, messages=len(log.messages),
                                    chunks=log.chunks, bad_chunks=log.bad_chunks,
                                    read_error=None if log.closed_cleanly else log.error,
                                    stats=dict(stats, properties=prop), problems=problems))
            log.messages = []  # free memory before the next file
    finally:
        rec.flush()
        if mode not in ("none", "serve"):  # a server keeps serving: replay_main waits for Ctrl-C
            rec.disconnect()
    return ReplayResult(runs=runs, rrd=target if mode == "save" else None, target=mode,
                        seconds=time.perf_counter() - t0, read_seconds=read_s)


def _run_info(log) -> tuple[RunInfo, list[str]]:
    """What replay draws a run with, from its metadata, each field checked: the NE, N, edges, step
    and kind of the file's scenario when it rebuilds (not the metadata's when they differ), else
    the metadata's with edges and N in range; what was skipped in the file or does not match its
    messages is in the problems."""
    problems, _notes, ne, sc = verify_metadata(log, log.counts)
    for kind, n in sorted(log.malformed.items()):
        problems.append(f"skipped {n} malformed {kind}(s)")
    problems += log.chunk_errors
    info = None
    md = log.metadata
    for drop in ((), ("scenario",), ("scenario", "graph", "algorithm")):
        try:
            info = RunInfo.from_metadata({k: v for k, v in md.items() if k not in drop})
            break
        except Exception:  # a crafted table from_metadata did not foresee: without it
            problems.append(f"metadata: {', '.join(sorted({'scenario', 'graph', 'algorithm'} - set(drop)))} "
                            "not usable (ignored)")
    if info is None:
        info = RunInfo()
    for attr in ("run", "name", "kind", "scenario", "path"):
        if not isinstance(getattr(info, attr), (str, type(None))):
            setattr(info, attr, None)
    if not isinstance(info.raw, (dict, type(None))):
        info.raw = None
    if not isinstance(info.algorithm, (dict, type(None))):
        info.algorithm = None
    if info.step is not None and not (math.isfinite(info.step) and info.step > 0):
        info.step = None
    if not (type(info.n_players) is int and 1 <= info.n_players <= MAX_PLAYERS):
        info.n_players = None
    info.ne = ne
    info.n = None if ne is None else len(ne)
    if sc is not None:  # the file's scenario, rebuilt, governs what the metadata repeats of it
        info.n_players, info.step, info.kind = sc.N, sc.law.h, sc.law.kind
        info.edges = [(int(i), int(j)) for i, j in sc.edge_index()]
    if info.edges is not None:
        N = info.n_players or MAX_PLAYERS
        ok = [(i, j) for i, j in dict.fromkeys(info.edges)
              if type(i) is int and type(j) is int and 1 <= i <= N and 1 <= j <= N and i != j]
        if len(ok) != len(info.edges):
            problems.append(f"graph edges: {len(info.edges) - len(ok)} of {len(info.edges)} not an edge "
                            f"between two of players 1..{N} (ignored)")
        info.edges = ok or None
        if info.n_players is None and ok:
            info.n_players = max(max(e) for e in ok)
    return info, problems


def _first_estimate(msgs):
    """The first ``est`` message on an ``out/`` key among ``msgs``, decoded, or None."""
    from nashnet.core import wire

    for m in msgs:
        if "/out/" in m.topic:
            try:
                rec = wire.decode(m.data)
            except Exception:  # rejected records are counted where they are replayed
                continue
            if rec.KIND == "est":
                return rec
    return None


def _t_span(log) -> tuple[float, float] | None:
    """Algorithm time of the first and the last estimate in the log (cheap: decodes two)."""
    a, b = _first_estimate(log.messages), _first_estimate(reversed(log.messages))
    return None if a is None or b is None else (min(a.t, 0.0), b.t)


def _guess_players(log) -> int | None:
    rec = _first_estimate(log.messages)
    return None if rec is None else len(rec.psi_in)


# -- command line -----------------------------------------------------------------------------


def add_replay_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("mcap", nargs="+", metavar="FILE.mcap", help="MCAP log(s); several files are overlaid as named runs")
    # Rerun's own script flags (--headless, --connect, --serve, --url, --save, --stdout), as every
    # Rerun example has them; --connect also takes the URL itself, as before, and --no-spawn stays
    # as the old name of --headless
    rr.script_add_args(parser)
    parser._handle_conflict_resolve(None, [("--connect", parser._option_string_actions["--connect"])])
    parser.add_argument("--connect", nargs="?", const="", default=None, metavar="URL",
                        help="send to a running Rerun viewer/server (default URL: --url, else Rerun's "
                             "rerun+http://127.0.0.1:9876/proxy)")
    parser.add_argument("--no-spawn", dest="headless", action="store_true", help="the same as --headless")
    parser.add_argument("--name", action="append", default=None, metavar="NAME",
                        help="name of each run, in file order (default: the algorithm kind in the metadata)")
    parser.add_argument("--check", action="store_true",
                        help="only check the file(s): channels, counts, closed cleanly, recovered bytes, time span")
    parser.add_argument("--verify", action="store_true",
                        help="with --check: the recorder's signature must be there and match (exit 4 if not); "
                             "without it, --check still reports a signature that does not match")
    parser.add_argument("--ca", metavar="FILE", default=None,
                        help="with --check: the run's CA to pin the signature to (credentials/<role>.json of the "
                             "run, or a CA certificate PEM); default: the CA the file carries")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a summary")
    return parser


def _fmt_run(r: ReplayedRun) -> list[str]:
    st = r.stats
    head = f"{r.name}: {r.path} ({r.kind or 'kind ?'}, run {r.run or '?'})"
    lines = [head]
    if r.closed_cleanly:
        lines.append(f"  closed cleanly; {r.messages} messages in {r.chunks} chunks")
    else:
        pct = 100.0 * r.recovered_bytes / r.file_size if r.file_size else 0.0
        lines.append(f"  NOT closed cleanly: recovered {r.messages} messages from {r.recovered_bytes} of "
                     f"{r.file_size} bytes ({pct:.1f}%) in {r.chunks} complete chunks; {r.read_error}")
    for q in r.problems:
        lines.append(f"  PROBLEM: {q}")
    props = st.get("properties") or {}
    if props:
        lines.append("  properties: " + ", ".join(f"{k} {v}" for k, v in props.items()))
    kinds = ", ".join(f"{k} {n}" for k, n in st.get("by_kind", {}).items())
    lines.append(f"  by kind: {kinds or '-'}")
    steps = st.get("steps", {})
    if steps:
        lines.append("  steps logged per player: " + ", ".join(f"{j}: {n}" for j, n in steps.items()))
    err = st.get("relative_error")
    lines.append(f"  relative error at step {st.get('relative_error_step')}, the last one sent: {err:.3e} "
                 f"({st.get('error_steps', 0)} steps with all estimates)"
                 if err is not None else "  relative error: not computed (no NE in metadata or no complete step)")
    rej = st.get("rejected", {})
    lines.append(f"  attacks on/off: {st.get('attacks_on', 0)}/{st.get('attacks_off', 0)}; "
                 f"late (as the receivers reported): {st.get('late', 0)}; "
                 f"rejected here: {rej.get('total', 0)}" + (f" {rej.get('reasons')}" if rej.get("total") else "")
                 + f", by the participants: {st.get('rejected_by_participants', 0)}"
                 + (f"; duplicates: {st['duplicates']}" if st.get("duplicates") else ""))
    if st.get("reports"):
        lines.append(f"  reports from: {', '.join(st['reports'])}")
    return lines


def replay_main(args: argparse.Namespace) -> int:
    """Run ``nashnet replay`` with parsed ``args``. Exit code: 0 ok; with --check, 3 if a file
    was not closed cleanly (its complete chunks are still readable) or does not agree with itself,
    4 if its signature does not match (or, with --verify, it has none); 1 on an unreadable file."""
    if args.check:
        from nashnet.recorder import signing

        ca_pem = None
        if args.ca is not None:
            try:
                ca_pem = signing.ca_of(args.ca)
            except ValueError as e:
                print(f"nashnet replay: {e}", file=sys.stderr)
                return 2
        infos = []
        code = 0
        for p in args.mcap:
            try:
                info = check(p)
            except OSError as e:
                info = {"path": p, "error": str(e), "closed_cleanly": False, "readable": False}
                code = 1
            else:
                info["readable"] = info.get("recovered_bytes", 0) > 8
                if not info["readable"]:
                    code = 1
                else:
                    try:
                        v = signing.verify(p, info["channels"], ca_pem=ca_pem, closed_cleanly=info["closed_cleanly"])
                    except (OSError, signing.SigningError, subprocess.SubprocessError) as e:
                        v = signing.Verdict("invalid", problems=[f"could not be checked: {e}"])
                    info["signature"] = v.as_dict()
                    if v.status == "invalid" or (args.verify and not v.ok):
                        code = 4 if code != 1 else code
                    elif (not info["closed_cleanly"] or not info.get("intact", True)) and code == 0:
                        code = 3  # readable, but truncated or damaged: messages were lost
            infos.append(info)
        if args.json:
            print(json.dumps(infos[0] if len(infos) == 1 else {"files": infos}, sort_keys=True), file=json_stdout())
        else:
            for info in infos:
                print(format_check(info) if "channels" in info else f"{info['path']}: {info['error']}")
                if "signature" in info:
                    print(f"  {info['signature']['line']}")
        return code
    try:
        connect = args.connect if args.connect else (args.url or "rerun+http://127.0.0.1:9876/proxy"
                                                     if args.connect is not None else None)
        res = replay(args.mcap, save=args.save, spawn=not args.headless, connect=connect, names=args.name,
                     serve=args.serve, stdout=args.stdout)
    except (OSError, ValueError) as e:
        if args.json:
            print(json.dumps({"error": str(e)}), file=json_stdout())
        else:
            print(f"nashnet replay: {e}", file=sys.stderr)
        return 1
    # a replay that lost messages (truncated file, corrupt chunks) is not a success
    code = 3 if any(not r.closed_cleanly or r.bad_chunks or r.problems for r in res.runs) else 0
    out = sys.stderr if args.stdout else sys.stdout  # with --stdout, stdout is the .rrd stream
    if args.json:  # with --stdout, stdout is the .rrd stream: the JSON goes to stderr
        print(json.dumps(res.as_dict(), sort_keys=True), file=sys.stderr if args.stdout else json_stdout())
        return code
    for r in res.runs:
        print("\n".join(_fmt_run(r)), file=out)
    where = {"save": f"saved to {res.rrd}", "connect": f"sent to {args.connect}", "spawn": "sent to a new viewer",
             "serve": "served (gRPC and web viewer) until Ctrl-C", "stdout": "written to stdout",
             "none": "nothing sent (--headless)"}[res.target]
    print(f"replayed {sum(r.messages for r in res.runs)} messages in {res.seconds:.2f} s "
          f"(reading {res.read_seconds:.2f} s); {where}", file=out)
    if res.target == "serve":
        try:
            while True:
                time.sleep(1)
        except KeyboardInterrupt:
            pass
    if code:
        print("nashnet replay: messages were lost, or the file does not agree with itself (see above): exit 3",
              file=sys.stderr)
    return code


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="nashnet replay", description="MCAP log(s) to Rerun.")
    add_replay_args(parser)
    return replay_main(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
