"""nashnet lockstep against the bare Zenoh floor of the same topology, measured in one run.

The floor is ``../shared/bench/zenoh_lockstep_floor.py`` (N player processes and one relay,
peer mode on 127.0.0.1, one put per edge, the step taken in the Zenoh callback, no algorithm):
what Zenoh and Python alone allow. Beside it, in interleaved rounds so that the machine's drift
hits every variant alike: ``nashnet run`` in lockstep through the jammer, with and without
attacks, and (``--record``) with the MCAP recorder. Rates are the slowest player's, measured
the way the floor measures them (from its step 0 to its last step); start-up is launch to the
last player's step 0.

    python bench/bench_floor.py [--players 5,10] [--steps 3000] [--rounds 2] [--record] [--json]
                                [--before DIR] [--per-receiver] [--tls-floor] [--no-jammer] [--broadcast] [--disropt]
                                [--plot PNG]

--per-receiver --tls-floor --disropt: the bare things beside the anchor. The floor with the
jammer's bundling (one put per receiver and step, as nashnet relays) and the floor over mutual
TLS (nashnet's default transport, ``floor_tls.py``) bound what any implementation of this process
model can reach; with --disropt every row also gets its ratio to DISROPT's rate of the same round.
--no-jammer adds the design without a man in the middle, as DISROPT has it: nashnet with
``runtime.jammer = false`` and the floor with no relay (``floor_direct.py``). --broadcast adds the
floor whose relay puts a step once for all receivers (``floor_broadcast.py``).

--before DIR: A/B against another version of nashnet, interleaved in the same rounds: DIR holds
a ``nashnet`` package (e.g. ``git archive`` of an older commit with agents/, attacker/,
recorder/ and, from 2026-12-22 on, display/ copied under nashnet/) that the "before" runs
import through PYTHONPATH.

The floor and DISROPT are external anchors (``bench/_common.py``: ``../shared/bench`` beside the
checkout, ``--anchor-dir`` or ``NASHNET_FLOOR_DIR``); where one is missing its columns are skipped
with the reason printed, and the rates stand alone.

--ab-patch MODULE:ATTR=VALUE: also nashnet with that attribute patched in every process it starts
(``bench/_ab/sitecustomize.py``), e.g. ``nashnet.attacker.jammer:Jammer.RECEIVE=callback`` (samples
on Zenoh's RX thread) or ``nashnet.recorder.process:_Writer.POLL_S=0.02``. With --record,
``nashnet.recorder.mcap_log:McapLogWriter.count_only=true`` is the floor of recording over Zenoh, a
recorder that receives and counts every message and writes none of them (what any subscriber to
the whole run costs: the second destination of every put, and receiving).
"""
import json
import os
import statistics
import sys
import tempfile
import time

from _common import (DISROPT_TOOL, FLOOR_TOOL, HERE, anchor, env, parser, patched_env, player_counts, scratch,
                     set_anchor_dir)
from bench_lockstep import scenario
from nashnet.runtime.launcher import run


def floor_command(N: int, steps: int, relay: str = "per-edge", tls: bool = False) -> list[str]:
    """The floor tool's command line (it prints one JSON line): relay per-edge or per-receiver
    (the shared tool, or floor_tls.py over mutual TLS), "none" (floor_direct.py, [--tls]) or
    "broadcast" (floor_broadcast.py)."""
    if relay == "none":
        tool, args = os.path.join(HERE, "floor_direct.py"), ["--tls"] if tls else []
    elif relay == "broadcast":
        tool, args = os.path.join(HERE, "floor_broadcast.py"), []
    else:
        tool = os.path.join(HERE, "floor_tls.py") if tls else anchor(FLOOR_TOOL)[0]
        args = ["--relay", relay]
    return [sys.executable, tool, "--players", str(N), "--steps", str(steps), *args, "--json"]


def floor(N: int, steps: int, relay: str = "per-edge", tries: int = 3, tls: bool = False,
          timeout: float | None = None) -> float:
    """The floor tool in its own process group, with a timeout: under heavy load a first put
    can beat a subscription to the relay, and the bare topology (no barrier) then waits forever.
    tls: the same tool over nashnet's default transport, mutual TLS (floor_tls.py).
    relay "none": the same tool's players with no relay, one hop a message (floor_direct.py)."""
    import signal
    import subprocess
    for _ in range(tries):
        p = subprocess.Popen(floor_command(N, steps, relay, tls), stdout=subprocess.PIPE, text=True,
                             start_new_session=True)
        try:
            out, _ = p.communicate(timeout=timeout if timeout is not None else 30 + steps / 20)
            if p.returncode == 0:
                return json.loads(out.strip().splitlines()[-1])["steps_per_s"]
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        print(f"floor N={N} {relay}: hung or failed, again", file=sys.stderr)
    raise SystemExit("the floor tool did not finish")


class OutMonitor:
    """A/B for the launcher's old out/* subscription: a second session in this (the
    launcher's) process that decodes every estimate and accumulates its error, as it did."""

    def __init__(self, sc, seed_port: int):
        import zenoh

        from nashnet.core import wire
        from nashnet.runtime import zconf
        from nashnet.runtime.launcher import ErrorTracker
        tracker, rej = ErrorTracker(sc.x_star, sc.N, sc.steps), wire.RejectCounter()

        def on(sample):
            rec = wire.safe_decode(sample.payload.to_bytes(), rej, key=str(sample.key_expr), n=sc.game.n, players=sc.N)
            if rec is not None:
                tracker.add(rec.k, rec.x)
        self.s = zenoh.open(zconf.loopback_config(None, [seed_port]))
        self.sub = self.s.declare_subscriber("nashnet/*/out/*", zenoh.handlers.Callback(on, indirect=False))

    def close(self):
        self.sub.undeclare()
        self.s.close()


def nashnet_rate(N: int, steps: int, attack: bool, record: bool, out: str, monitor: bool = False,
                 insecure: bool = False, jammer: bool = True) -> dict:
    from nashnet.runtime import zconf
    sc = scenario(N, steps, attack, jammer)
    seed = zconf.free_ports(1)[0]
    mon = OutMonitor(sc, seed) if monitor else None
    t0 = time.perf_counter()
    kw = {"insecure": True} if insecure else {}  # the floor has no TLS: nashnet without it, beside
    try:
        res = run(sc, out_dir=out, record=record, timeout=600, seed_port=seed, **kw)
    finally:
        if mon:
            mon.close()
    total = time.perf_counter() - t0
    if not res.ok:
        raise SystemExit(f"N={N} attack={attack} record={record}: run failed: {res.problems}")
    rates = [r["steps_per_s"] for role, r in res.reports.items() if role.startswith("player/")]
    return {"steps_per_s": min(rates), "startup_s": res.startup_s, "total_s": total}


def demo_runs(out: str) -> list[dict]:
    """``nashnet demo``'s two networked runs (the bundled energy scenario, recorder on): the
    resilient law, then the hold baseline, each timed from the call to its return (run
    credentials, spawn, start-up, 8,000 steps, reports, shutdown)."""
    from nashnet.core import scenario as scn
    sc = scn.load(scn.bundled("energy"))
    rows = []
    for law in (sc, sc.with_changes(kind="baseline", on_loss="hold")):
        t0 = time.perf_counter()
        res = run(law, out_dir=out, record=True, timeout=600)
        total = time.perf_counter() - t0
        if not res.ok:
            raise SystemExit(f"demo {law.law.kind}: run failed: {res.problems}")
        rows.append({"law": law.law.kind, "steps": law.steps, "total_s": total, "startup_s": res.startup_s})
    return rows


def floor_timed(N: int, steps: int) -> dict:
    """The floor tool's rate, and its whole wall time as a process (its start includes a fixed 1.5 s)."""
    t0 = time.perf_counter()
    rate = floor(N, steps)
    return {"steps_per_s": rate, "total_s": time.perf_counter() - t0, "steps_s": steps / rate}


def disropt(N: int) -> dict:
    """DISROPT's average consensus over Open MPI (the anchor ``disropt_anchor.sh``, which
    installs Open MPI and DISROPT on first use): iterations per second, one process per agent."""
    import subprocess
    p = subprocess.run(["bash", anchor(DISROPT_TOOL)[0], str(N)], capture_output=True,
                       text=True, timeout=900)
    for line in p.stdout.splitlines():
        if line.startswith("RESULT"):
            return {"steps_per_s": float(dict(f.split("=", 1) for f in line.split()[1:])["it_per_s"])}
    raise SystemExit(f"DISROPT anchor printed no RESULT: {p.stderr[-1000:]}")


def with_env(kv: str, fn):
    """fn() with one environment variable set (the launcher's children inherit it)."""
    with env(kv):
        return fn()


def nashnet_before(tree: str, N: int, steps: int, attack: bool, record: bool, jammer: bool = True) -> dict:
    import subprocess
    env = {**os.environ, "PYTHONPATH": os.path.abspath(tree)}
    p = subprocess.run([sys.executable, os.path.abspath(__file__), "--one",
                        f"{N},{steps},{int(attack)},{int(record)},{int(jammer)}"],
                       env=env, cwd=tempfile.gettempdir(), capture_output=True, text=True, timeout=900)
    if p.returncode:
        raise SystemExit(f"before: {p.stderr[-2000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def main():
    if len(sys.argv) == 3 and sys.argv[1] == "--one":  # one run, for --before
        N, steps, attack, record, jammer = (int(x) for x in sys.argv[2].split(","))
        print(json.dumps(nashnet_rate(N, steps, bool(attack), bool(record), scratch(),
                                      jammer=bool(jammer))))
        return
    ap = parser(__doc__, players="5,10", steps=3000, rounds=2, json=True, anchor=True)
    ap.add_argument("--before", metavar="DIR", help="also run the nashnet variants from this older package tree")
    ap.add_argument("--record", action="store_true", help="also N with attacks and the MCAP recorder")
    ap.add_argument("--per-receiver", action="store_true", help="also the floor with per-receiver bundling")
    ap.add_argument("--insecure", action="store_true", help="also nashnet without TLS/ACL (as the floor)")
    ap.add_argument("--tls-floor", action="store_true",
                    help="also the floor over mutual TLS, nashnet's default transport (floor_tls.py; "
                         "per-receiver too with --per-receiver, with no relay with --no-jammer)")
    ap.add_argument("--ab-monitor", action="store_true", help="also nashnet with an out/* monitor (the launcher before)")
    ap.add_argument("--ab-env", metavar="KEY=VALUE", action="append", default=[],
                    help="also nashnet with this environment variable set for its processes (repeatable: "
                         "one variant each), e.g. ZENOH_RUNTIME='(rx: (worker_threads: 2))' or "
                         "NASHNET_MCAP_BATCH=0; with --record the variant has attacks and the recorder")
    ap.add_argument("--ab-patch", metavar="MODULE:ATTR=VALUE", action="append", default=[],
                    help="also nashnet with this attribute patched in every process it starts (repeatable: one "
                         "variant each), e.g. nashnet.attacker.jammer:Jammer.RECEIVE=callback; with --record "
                         "the variant has attacks and the recorder")
    ap.add_argument("--no-jammer", action="store_true",
                    help="also nashnet with no jammer (runtime.jammer = false: one hop a message, as DISROPT) "
                         "and the floor with no relay (floor_direct.py)")
    ap.add_argument("--broadcast", action="store_true",
                    help="also the floor with a broadcasting relay: one put a step for all receivers (floor_broadcast.py)")
    ap.add_argument("--disropt", action="store_true",
                    help="also DISROPT's consensus over Open MPI (the anchor script; installs on first use)")
    ap.add_argument("--demo", action="store_true",
                    help="only nashnet demo's two networked runs against the floor's 8,000 steps, interleaved")
    ap.add_argument("--plot", metavar="PNG", help="also draw every variant's ratios, per round and median (matplotlib)")
    a = ap.parse_args()
    for spec in a.ab_patch:
        patched_env([spec])  # each checked before the first round
    set_anchor_dir(a.anchor_dir)
    has_floor = skipped(FLOOR_TOOL, "the floor columns and the ratios to it")
    a.disropt = a.disropt and skipped(DISROPT_TOOL, "the DISROPT column")
    if a.demo:
        return demo_main(a, has_floor)
    out = scratch()
    rows: dict[tuple, list] = {}
    for rnd in range(a.rounds):
        for N in player_counts(a.players):
            variants = [("floor per-edge", lambda: {"steps_per_s": floor(N, a.steps)})]
            if a.disropt:
                variants.append(("DISROPT (Open MPI)", lambda: disropt(N)))
            if a.per_receiver:
                variants.append(("floor per-receiver", lambda: {"steps_per_s": floor(N, a.steps, "per-receiver")}))
            if a.broadcast:
                variants.append(("floor broadcast", lambda: {"steps_per_s": floor(N, a.steps, "broadcast")}))
            if a.no_jammer:
                variants.append(("floor no relay", lambda: {"steps_per_s": floor(N, a.steps, "none")}))
                if a.tls_floor:
                    variants.append(("floor no relay mTLS", lambda: {"steps_per_s": floor(N, a.steps, "none", tls=True)}))
            if a.tls_floor:
                variants.append(("floor per-edge mTLS", lambda: {"steps_per_s": floor(N, a.steps, tls=True)}))
                if a.per_receiver:
                    variants.append(("floor per-receiver mTLS",
                                     lambda: {"steps_per_s": floor(N, a.steps, "per-receiver", tls=True)}))
            if a.before:
                variants += [("before", lambda: nashnet_before(a.before, N, a.steps, False, False)),
                             ("before attacks", lambda: nashnet_before(a.before, N, a.steps, True, False))]
                if a.record:
                    variants.append(("before attacks MCAP", lambda: nashnet_before(a.before, N, a.steps, True, True)))
                if a.no_jammer:
                    variants.append(("before no jammer", lambda: nashnet_before(a.before, N, a.steps, False, False, False)))
            if a.ab_monitor:
                variants.append(("nashnet + out monitor", lambda: nashnet_rate(N, a.steps, False, False, out, True)))
            variants += [("nashnet", lambda: nashnet_rate(N, a.steps, False, False, out)),
                         ("nashnet attacks", lambda: nashnet_rate(N, a.steps, True, False, out))]
            for kv in a.ab_env:
                name = ("nashnet attacks MCAP " if a.record else "nashnet ") + kv
                variants.append((name[:48], lambda kv=kv: with_env(kv, lambda: nashnet_rate(N, a.steps, a.record, a.record, out))))
            for spec in a.ab_patch:
                name = ("nashnet attacks MCAP " if a.record else "nashnet ") + spec.rpartition(":")[2]

                def patched(spec=spec):
                    with env(**patched_env([spec])):
                        return nashnet_rate(N, a.steps, a.record, a.record, out)
                variants.append((name[:48], patched))
            if a.insecure:
                variants += [("nashnet insecure", lambda: nashnet_rate(N, a.steps, False, False, out, insecure=True)),
                             ("nashnet insecure attacks", lambda: nashnet_rate(N, a.steps, True, False, out, insecure=True))]
                if a.no_jammer:
                    variants.append(("nashnet insecure no jammer",
                                     lambda: nashnet_rate(N, a.steps, False, False, out, insecure=True, jammer=False)))
            if a.no_jammer:
                variants.append(("nashnet no jammer", lambda: nashnet_rate(N, a.steps, False, False, out, jammer=False)))
            if a.record:
                variants.append(("nashnet attacks MCAP", lambda: nashnet_rate(N, a.steps, True, True, out)))
            if not has_floor:  # every floor variant runs the anchor (floor_*.py wrap it)
                variants = [(name, fn) for name, fn in variants if not name.startswith("floor")]
            for name, fn in variants:
                r = fn()
                rows.setdefault((N, name), []).append(r)
                extra = f"  start-up {r['startup_s']:.2f} s" if r.get("startup_s") is not None else ""
                print(f"round {rnd + 1} N={N:<3} {name:<24} {r['steps_per_s']:>7.0f} steps/s{extra}", flush=True)
    print("\nsteps/s (each round)" + (", ratio to the per-edge floor of the same round" if has_floor else "")
          + (" and to DISROPT's" if a.disropt else "") + f"; {a.steps} steps")
    summary = []
    for (N, name), rs in rows.items():
        per_round = lambda base: [r["steps_per_s"] / b["steps_per_s"] for r, b in zip(rs, rows[(N, base)])]  # noqa: E731
        ratios = per_round("floor per-edge") if has_floor else None
        vs_disropt = per_round("DISROPT (Open MPI)") if a.disropt else None
        su = [r["startup_s"] for r in rs if r.get("startup_s") is not None]
        s = {"N": N, "variant": name, "steps_per_s": [round(r["steps_per_s"]) for r in rs],
             **({"vs_floor": [round(x, 2) for x in ratios]} if ratios else {}),
             **({"vs_disropt": [round(x, 2) for x in vs_disropt]} if vs_disropt else {}),
             "startup_s": [round(x, 2) for x in su] or None}
        summary.append(s)
        print(f"N={N:<3} {name:<24} {' / '.join(str(x) for x in s['steps_per_s']):>16}   "
              + (f"x floor {_ratios(ratios)}" if ratios else "") + (f"   x DISROPT {_ratios(vs_disropt)}" if vs_disropt else "")
              + (f"   start-up median {statistics.median(su):.2f} s" if su else ""))
    if a.plot and not (has_floor or a.disropt):
        print("figure skipped: no anchor to draw ratios against")
    elif a.plot:
        plot(summary, a.plot, "vs_disropt" if a.disropt else "vs_floor", a.steps)
        print(f"figure: {a.plot}")
    if a.json:
        print(json.dumps(summary))


def plot(summary: list[dict], path: str, field: str, steps: int) -> None:
    """Each variant's per-round ratios (dots) and their median (bar), one panel per N, against
    the anchor at 1: where nashnet (blue; --before orange) sits between DISROPT and the bare floors (grey)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    Ns = sorted({s["N"] for s in summary})
    names = [n for n in dict.fromkeys(s["variant"] for s in summary)  # the anchor is the line at 1
             if not (field == "vs_disropt" and n == "DISROPT (Open MPI)")]
    fig, axes = plt.subplots(1, len(Ns), figsize=(5.2 * len(Ns), 0.42 * len(names) + 1.6), sharey=True, squeeze=False)
    for ax, N in zip(axes[0], Ns):
        for y, name in enumerate(names):
            s = next((s for s in summary if s["N"] == N and s["variant"] == name), None)
            if s is None:
                continue
            xs = s[field]
            colour = ("tab:blue" if name.startswith("nashnet") else "tab:orange" if name.startswith("before")
                      else "tab:grey")
            ax.barh(y, statistics.median(xs), color=colour, alpha=0.35, height=0.6)
            ax.plot(xs, [y] * len(xs), "o", color=colour, ms=4)
        ax.axvline(1.0, color="black", lw=0.8)
        ax.set_title(f"N = {N}")
        ax.set_xlabel("rate ÷ " + ("DISROPT's (Open MPI), same round" if field == "vs_disropt"
                                    else "the per-edge floor's, same round"))
        ax.grid(axis="x", alpha=0.3)
    axes[0][0].set_yticks(range(len(names)), names)
    axes[0][0].invert_yaxis()
    fig.suptitle(f"lockstep steps/s as ratios measured in one run ({steps} steps a run; bar: median, dots: rounds)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _ratios(xs: list[float]) -> str:
    """Per-round ratios, and their median from three rounds on (a round can be hit by the
    machine's drift: the median says more than any one of them)."""
    text = " / ".join(f"{x:.2f}" for x in xs)
    return text + (f" (median {statistics.median(xs):.2f})" if len(xs) >= 3 else "")


def skipped(tool: str, what: str) -> bool:
    """True when the anchor ``tool`` is there; otherwise say which columns are skipped and why."""
    path, why = anchor(tool)
    if path is None:
        print(f"skipping {what}: {why}", flush=True)
    return path is not None


def demo_main(a, has_floor: bool) -> None:
    out = scratch()
    lines = []
    for rnd in range(a.rounds):
        f = floor_timed(5, 8000) if has_floor else None
        runs = demo_runs(out)
        if f:
            print(f"round {rnd + 1}: floor 8,000 steps in {f['steps_s']:.2f} s ({f['total_s']:.2f} s as a process)",
                  flush=True)
        for r in runs:
            lines.append(r)
            if f is None:
                print(f"  demo {r['law']:<9} {r['total_s']:6.2f} s (start-up {r['startup_s']:.2f} s)", flush=True)
                continue
            r.update(vs_floor_steps=r["total_s"] / f["steps_s"], vs_floor_process=r["total_s"] / f["total_s"])
            print(f"  demo {r['law']:<9} {r['total_s']:6.2f} s (start-up {r['startup_s']:.2f} s): "
                  f"{r['vs_floor_steps']:.2f}x the floor's steps, {r['vs_floor_process']:.2f}x its process", flush=True)
    if a.json:
        print(json.dumps(lines))


if __name__ == "__main__":
    main()
