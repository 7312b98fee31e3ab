"""``nashnet run`` and ``nashnet demo`` on the command line: their flags, the summary they print,
and the exit code. The launcher (:mod:`nashnet.runtime.launcher`) does the work and never prints."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .. import settings
from ..core.scenario import Scenario
from ..runtime import zconf
from ..runtime.launcher import RunResult, run
from .output import emit_json, scenario_arg as _scenario, table
def add_run_args(p: argparse.ArgumentParser, demo: bool = False) -> None:
    p.add_argument("--out", default="runs", help="directory for the run's MCAP, logs and .rrd (default ./runs)")
    p.add_argument("--tol", type=float, default=1e-6, help="tolerance for time_to_tol (default 1e-6)")
    p.add_argument("--timeout", type=float, default=300.0, help="give up after this many seconds (default 300)")
    p.add_argument("--rerun", default="save" if demo else "none",
                   help="live Rerun: none | spawn | save (FILE.rrd beside the MCAP) | connect URL")
    p.add_argument("--no-record", action="store_true", help="run without the recorder")
    p.add_argument("--foxglove", nargs="?", type=int, const=8765, metavar="PORT",
                   help="live view in Foxglove / Lichtblick: the recorder serves the run's channels over a "
                        "Foxglove WebSocket server on 127.0.0.1:PORT (default 8765; needs foxglove-sdk)")
    p.add_argument("--port", type=int, help="the launcher's seed port on 127.0.0.1 (default: a free one)")
    p.add_argument("--insecure", action="store_true",
                   help="no per-run certificates and no access control: anyone who reaches the run's "
                        "Zenoh network can speak on its keys (the summary says so)")
    if demo:
        p.add_argument("--no-baseline", action="store_true", help="skip the baseline run beside it")
    else:
        p.add_argument("--baseline", action="store_true", help="also run the baseline over the same network and schedule")
        p.add_argument("--runtime-mode", dest="runtime_mode", choices=["lockstep", "realtime"],
                       help="override runtime.mode (--mode is Zenoh's session mode)")
        p.add_argument("--detection", choices=["carrier", "timeout"], help="override runtime.detection")
        p.add_argument("--attach", action="store_true",
                       help="start nothing: coordinate players/jammer/recorder started elsewhere "
                            "(containers, other hosts) over the Zenoh flags below; needs --run")
        p.add_argument("--run", dest="run_id", help="run id (default: a fresh one)")
        zconf.add_zenoh_args(p)


def _print_summary(res: RunResult, laws: list | None = None) -> None:
    """``laws`` (the demo): the resilient run beside both baseline readings, in place of the table."""
    m = res.messages
    print(f"run {res.run}: {res.scenario}, {len(res.final_estimates)} players, {res.steps} steps, "
          f"{res.mode}/{res.detection}, {res.wall_s:.2f} s wall ({res.steps_per_s:.0f} steps/s)")
    print("NE x* = " + ", ".join(f"{v:.4f}" for v in res.ne))
    if laws is not None:
        _print_laws(laws, res.steps)
    else:
        rows = [[res.algorithm, res.relative_error, res.time_to_tol]]
        if res.baseline is not None:
            rows.append([res.baseline.algorithm, res.baseline.relative_error, res.baseline.time_to_tol])
        print(table(rows, ["algorithm", "final relative error", f"time to {res.tol:g}"]))
    # one estimate a player and step goes out once and travels every out-edge of its sender
    eq = "=" if m["edge_sent"] == m["delivered"] + m["dropped"] else "!="  # != shows up in the problems too
    print(f"messages: {m['sent']} estimates published; on the {len(res.edges)} edges {m['edge_sent']} {eq} "
          + (f"{m['delivered']} delivered + {m['dropped']} dropped by the jammer; " if "jammer" in res.reports else
             f"{m['delivered']} delivered, sender to receiver (no jammer); ")
          + f"late {m['late']}, lost {m['lost']}, rejected {m['rejected']}"
          + (f"; {m.get('recorded')} messages of every kind recorded" if "recorded" in m else ""))
    for role, reasons in (m.get("rejected_by") or {}).items():
        print(f"refused by {role}: " + ", ".join(f"{r} {n}" for r, n in sorted(reasons.items())))
    rt = res.to_dict().get("realtime")
    if rt:
        jit = max(r["tick_jitter_ms"]["p99"] for r in rt.values())
        ages = [r["data_age_ms"]["p50"] for r in rt.values() if r.get("data_age_ms")]
        age = f", data age p50 {max(ages):.2f} ms (worst player)" if ages else ""
        print(f"realtime: tick jitter p99 {jit:.2f} ms (worst player){age}")
        late = sum(r.get("ticks_late") or 0 for r in rt.values())
        print(f"realtime: {late} ticks began more than a period late (all players)")
    if res.security == "insecure":
        print("security: OFF (--insecure or an attach run without --credentials): no authentication, no "
              "access control; anyone on the run's Zenoh network could have spoken on its keys")
    else:
        print(f"security: {res.security} (a certificate per role, each role may put only on its own keys)")
    if res.mcap:
        print(f"MCAP: {res.mcap}")
    if res.baseline is not None and res.baseline.mcap:
        print(f"baseline MCAP: {res.baseline.mcap}")
    for p in res.notes:
        print(f"note: {p}")
    for p in res.problems + (res.baseline.problems if res.baseline else []):
        print(f"problem: {p}")


def _apply_overrides(sc: Scenario, args) -> Scenario:
    rt = {k: getattr(args, a) for k, a in (("mode", "runtime_mode"), ("detection", "detection"))
          if getattr(args, a, None)}
    if not rt:
        return sc
    from ..core.scenario import from_dict

    raw = json.loads(json.dumps(sc.raw))
    raw.setdefault("runtime", {}).update(rt)
    return from_dict(raw, source=sc.path)


def _fail(args, command: str, problem: str, code: int) -> int:
    """A run that failed: one line on stderr, and with --json one object with ok false on stdout."""
    print(f"nashnet {command}: error: {problem}", file=sys.stderr)
    if getattr(args, "json", False):
        emit_json({"ok": False, "problems": [problem], "run": getattr(args, "run_id", None)})
    return code


def _foxglove(args, command: str) -> int | None:
    """``--foxglove PORT``: the recorder (a child) is asked through its environment; an exit code
    if the request cannot be met."""
    if args.foxglove is None:
        return None
    from ..display.foxglove_live import available

    why = ("it is served by the recorder: drop --no-record" if args.no_record else
           "with --attach the recorder runs elsewhere: start it with `nashnet recorder --foxglove PORT`"
           if getattr(args, "attach", False) else available())
    if not why and not 0 < args.foxglove <= 65535:
        why = f"{args.foxglove} is not a port (1..65535)"
    if why:
        return _fail(args, command, f"--foxglove: {why}", 2)
    settings.hand_down("record_foxglove", args.foxglove)
    if not args.json:
        print(f"Foxglove: ws://127.0.0.1:{args.foxglove} (in Foxglove or Lichtblick: Open connection, "
              "Foxglove WebSocket)", flush=True)
    return None


def run_main(args) -> int:
    sc = _apply_overrides(_scenario(args.scenario), args)
    sc.x_star  # noqa: B018 - the NE first: a solver failure exits 3, a user gradient's 2, as in simulate
    if (code := _foxglove(args, "run")) is not None:
        return code
    zc = None
    if args.attach:
        if not args.run_id:
            return _fail(args, "run", "--attach needs --run RUN (the run id the participants use)", 2)
        for flag, given, fix in (("--port", args.port, "listen with -l/--listen ENDPOINT"),
                                 ("--baseline", args.baseline, "attach a second time to participants started "
                                                               "with the baseline scenario")):
            if given:
                return _fail(args, "run", f"{flag} does nothing with --attach: {fix}", 2)
        try:
            zc = zconf.config_from_args(args)
        except ValueError as exc:
            return _fail(args, "run", str(exc), 2)
    try:
        res = run(sc, out_dir=args.out, record=not args.no_record, rerun=args.rerun, tol=args.tol,
                  timeout=args.timeout, progress=not args.json, compare_baseline=args.baseline and not args.attach,
                  run_id=args.run_id, attach=args.attach, zenoh_config=zc, seed_port=args.port,
                  insecure=args.insecure)
        if args.attach:
            res.security = "mtls+acl" if args.credentials else "insecure"
    except (RuntimeError, TimeoutError) as exc:
        return _fail(args, "run", str(exc), 3 if "diverged at step" in str(exc) else 1)  # 3: did not converge
    if args.json:
        emit_json(res.to_dict())
    else:
        _print_summary(res)
    ok = res.ok and (res.baseline is None or res.baseline.ok)
    diverged = any(p.startswith("diverged at step") for p in res.problems)
    return 0 if ok else 3 if diverged else 1  # 3: did not converge, as simulate says it


def demo_main(args) -> int:
    """The main job on the embedded default: energy game, 5 peers, jammer, recorder."""
    from ..core import scenario as scn

    sc = scn.load(scn.bundled("energy"))
    if (code := _foxglove(args, "demo")) is not None:
        return code
    try:
        res = run(sc, out_dir=args.out, record=not args.no_record, rerun="none", tol=args.tol,
                  timeout=args.timeout, progress=not args.json, compare_baseline=not args.no_baseline,
                  insecure=args.insecure)
    except (RuntimeError, TimeoutError) as exc:
        return _fail(args, "demo", str(exc), 1)
    rrd = None
    if res.mcap and args.rerun != "none":
        rrd = _replay_to_rrd(res, args)
    if args.json:
        d = res.to_dict()
        d["rrd"] = rrd
        d["laws"] = _demo_laws(sc, res, args.tol)
        emit_json(d)
    else:
        _print_summary(res, laws=_demo_laws(sc, res, args.tol))
        if rrd:
            print(f"Rerun recording: {rrd}   (open with: rerun {rrd})")
    ok = res.ok and (res.baseline is None or res.baseline.ok)
    return 0 if ok else 1


def _demo_laws(sc: Scenario, res: RunResult, tol: float) -> list[dict]:
    """The resilient run beside both baseline readings under the same schedule. What did not
    run over the network (the `zero` reading; `hold` too with --no-baseline) comes from the
    in-process simulator, which lockstep runs equal to round-off."""
    from .. import api

    laws = [(res.algorithm, res, "network")]
    if res.baseline is not None:
        laws.append((res.baseline.algorithm, res.baseline, "network"))
    for on_loss in ("hold", "zero"):
        name = f"baseline/{on_loss}"
        if all(a != name for a, _, _ in laws):
            laws.append((name, api.simulate(sc.with_changes(kind="baseline", on_loss=on_loss), tol=tol), "simulator"))
    return [{"algorithm": a, "where": where, "relative_error": r.relative_error, "time_to_tol": r.time_to_tol,
             "converged": bool(r.relative_error < tol)} for a, r, where in laws]


def _print_laws(laws: list[dict], steps: int) -> None:
    print(f"the same attack schedule, {steps} steps, three laws:")
    for law in laws:
        t = law["time_to_tol"]
        verdict = (f"converged (final relative error {law['relative_error']:.2g}; below the tolerance from "
                   f"t = {t:.1f} s)" if law["converged"] else
                   f"did NOT converge (final relative error {law['relative_error']:.2g})")
        print(f"  {law['algorithm']:14s} [{law['where']:9s}] {verdict}")
    print("  [network]: lockstep over Zenoh through the jammer; [simulator]: in-process, same scenario and "
          "schedule (the two agree to round-off)")


def _replay_to_rrd(res: RunResult, args) -> str | None:
    """The demo's .rrd: both runs' MCAP logs replayed into one recording."""
    try:
        from ..display.replay import replay
    except ImportError:
        return None
    paths = [res.mcap] + ([res.baseline.mcap] if res.baseline is not None and res.baseline.mcap else [])
    rrd = str(Path(res.mcap).with_suffix(".rrd"))
    if args.rerun == "spawn":
        replay(paths, spawn=True)
        return None
    replay(paths, save=rrd, spawn=False)
    return rrd
