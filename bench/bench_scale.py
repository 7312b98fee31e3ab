"""Many players: step rate, start-up, memory and links per process against N.

    python bench/bench_scale.py [--players 5,10,20,50,100,200] [--steps 300] [--per-process 1,auto]
                                [--floor] [--plot docs/figures/scale.png]

Each N runs the energy game on a ring-with-chords digraph through the jammer, under a bounded
random attack schedule, with no recorder, twice: a 10-step run and a ``--steps`` run. The rate
is taken from the launcher's ``wall_s`` (start sent to last exit) of the long run minus that of
the 10-step run, so start-up and shutdown are out of it:
``steps/s = (steps - 10) / (wall_s(steps) - wall_s(10))``; player-steps/s is N times that, and
"x N=5" its ratio to the first N's player-steps/s in the same invocation. "start s" is the
10-step run's launch to step 0 (the last player's), "10-step s" its launch to exit.

While each long run goes, a thread samples every child process (``/proc/PID/status``: VmRSS,
RssAnon, Threads) and counts its established TCP connections (its socket inodes in
``/proc/net/tcp``): the largest player and the jammer are reported at their peak. ``--detail``
prints the per-role peaks. Memory and link counts do not depend on how loaded the machine is;
the rates do, so compare rates only within one invocation on a quiet machine. ``--floor``
adds, for each N, the bare topology over Zenoh with no algorithm (the per-edge floor anchor, the
same steps, run right after nashnet's) and nashnet's steps/s as a ratio to it.

``--per-process`` runs each N once per ``runtime.players_per_process`` value given (k: 1 is a
process per player, "auto" the launcher's choice): "k" is the value used, "procs" the player
processes, "proc MB" the largest player process's peak VmRSS (a host's, with k players in
it), "MB/pl" the player processes' peak VmRSS summed over N (shared library pages counted in
every process, as VmRSS does).
"""
import argparse
import json
import os
import sys
import tempfile
import threading
import time

sys.path.insert(0, os.path.dirname(__file__))

from bench_lockstep import scenario  # noqa: E402
import nashnet  # noqa: E402
from nashnet.runtime.launcher import players_per_process, run  # noqa: E402

SHORT = 10


def _role(pid: int) -> str | None:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            argv = fh.read().split(b"\0")
    except OSError:
        return None
    if b"nashnet.runtime.child" not in argv:
        return None
    i = argv.index(b"nashnet.runtime.child")
    cmd = argv[i + 1].decode() if len(argv) > i + 1 else "?"
    if cmd == "player" and b"--id" in argv:
        return f"player/{argv[argv.index(b'--id') + 1].decode()}"
    if cmd == "host" and b"--name" in argv:
        return f"player/host-{argv[argv.index(b'--name') + 1].decode()}"
    return cmd


def _hosted(pid: int) -> int:
    """Players in the process: a host's spec lists them; any other process holds one."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            argv = fh.read().split(b"\0")
        if b"--spec" in argv:
            with open(argv[argv.index(b"--spec") + 1]) as fh:
                return len(json.load(fh))
    except (OSError, ValueError, IndexError):
        pass
    return 1


def _status(pid: int) -> dict:
    out = {}
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            k, _, v = line.partition(":")
            if k in ("VmRSS", "RssAnon", "RssFile", "Threads"):
                out[k] = int(v.split()[0])
    return out


def _established() -> set[str]:
    """Inodes of the established TCP sockets in this network namespace."""
    inodes = set()
    for f in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            with open(f) as fh:
                next(fh)
                for line in fh:
                    p = line.split()
                    if p[3] == "01":
                        inodes.add(p[9])
        except OSError:
            pass
    return inodes


def _links(pid: int, est: set[str]) -> int:
    n = 0
    try:
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                t = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if t.startswith("socket:[") and t[8:-1] in est:
                n += 1
    except OSError:
        pass
    return n


def _thread_names(pid: int) -> str:
    """``rx-0 x1, python x3, ...``: the process's threads by name (Zenoh's are rx-, tx-, app-, ...)."""
    names: dict[str, int] = {}
    try:
        for t in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{t}/comm") as fh:
                n = fh.read().strip()
            names[n] = names.get(n, 0) + 1
    except OSError:
        pass
    return ", ".join(f"{n} x{c}" for n, c in sorted(names.items()))


class Sampler(threading.Thread):
    """Peak VmRSS/RssAnon/Threads/links per role of this process's children, every ``period`` s."""

    def __init__(self, period: float = 0.5, threads: bool = False):
        super().__init__(daemon=True)
        self.period, self.peak, self.stop_ev, self.threads = period, {}, threading.Event(), threads
        self.me = os.getpid()

    def children(self):
        for d in os.listdir("/proc"):
            if d.isdigit():
                try:
                    with open(f"/proc/{d}/stat") as fh:
                        ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
                except (OSError, ValueError, IndexError):
                    continue
                if ppid == self.me:
                    yield int(d)

    def sample(self):
        est = _established()
        for pid in list(self.children()):
            role = _role(pid)
            if role is None:
                continue
            try:
                st = _status(pid)
            except OSError:
                continue
            st["links"] = _links(pid, est)
            st["players"] = _hosted(pid) if role.startswith("player/") else 0
            try:  # USS: what this process alone holds (shared libraries' pages count once per machine)
                with open(f"/proc/{pid}/smaps_rollup") as fh:
                    st["Private"] = sum(int(ln.split()[1]) for ln in fh if ln.startswith("Private_"))
            except OSError:
                pass
            pk = self.peak.setdefault(role, {})
            if st.get("VmRSS", 0) > pk.get("VmRSS", 0) and self.threads:
                pk["thread_names"] = _thread_names(pid)
            for k, v in st.items():
                pk[k] = max(pk.get(k, 0), v)
        pk = self.peak.setdefault("launcher", {})
        pk["links"] = max(pk.get("links", 0), _links(self.me, est))

    def run(self):
        while not self.stop_ev.wait(self.period):
            self.sample()


def with_k(N: int, steps: int, k: str):
    """The bench scenario with runtime.players_per_process = k ("auto" or a whole number)."""
    raw = dict(scenario(N, steps, True).raw)
    raw["runtime"] = {"players_per_process": k if k == "auto" else int(k)}
    return nashnet.scenario_from_dict(raw)


def one(N: int, steps: int, out: str, sample: bool, threads: bool = False, k: str = "1"):
    sampler = Sampler(threads=threads) if sample else None
    if sampler:
        sampler.start()
    t0 = time.monotonic()
    try:
        res = run(with_k(N, steps, k), out_dir=out, record=False, timeout=900, progress=False)
    finally:
        if sampler:
            sampler.stop_ev.set()
            sampler.join()
    return res, time.monotonic() - t0, (sampler.peak if sampler else {})


def sim_equal(N: int, steps: int, res) -> float:
    """Largest |x_run - x_simulated| over the players' final estimates."""
    import numpy as np

    import nashnet

    sim = nashnet.simulate(scenario(N, steps, True))
    return float(np.max(np.abs(np.asarray(res.final_estimates) - np.asarray(sim.final_estimates))))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--players", default="5,10,20,50,100,200")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--plot", metavar="PNG", help="write player-steps/s and memory against N")
    ap.add_argument("--detail", action="store_true", help="print every role's peak RSS, threads and links")
    ap.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    ap.add_argument("--per-process", default="1", metavar="K,...",
                    help="runtime.players_per_process values to run each N with (whole numbers or auto)")
    ap.add_argument("--floor", action="store_true",
                    help="also the bare topology over Zenoh at each N (the per-edge floor anchor, "
                         "../shared/bench/zenoh_lockstep_floor.py; skipped with the reason when absent)")
    ap.add_argument("--floor-max", type=int, default=50, metavar="N",
                    help="the floor only up to this N (default 50: the anchor, a process per player, did "
                         "not finish at N = 100 on a 2-core machine)")
    args = ap.parse_args()
    floor_skip = ""
    if args.floor:
        from _common import FLOOR_TOOL, anchor

        floor_skip = anchor(FLOOR_TOOL)[1]
        if floor_skip:
            print(f"floor column skipped: {floor_skip}")
    ks = [k.strip() for k in args.per_process.split(",") if k.strip()]
    if not ks or any(k != "auto" and not (k.isdigit() and int(k) >= 1) for k in ks):
        ap.error(f"--per-process: expected comma-separated whole numbers >= 1 or auto, got {args.per_process!r}")
    if args.steps <= SHORT:
        ap.error(f"--steps: must be more than {SHORT} (the short run's), e.g. --steps 300")
    try:
        Ns = [int(x) for x in args.players.split(",")]
    except ValueError:
        ap.error(f"--players: expected comma-separated integers, got {args.players!r}")
    out = tempfile.mkdtemp(prefix="nashnet-scale-")
    print(f"{'N':>4} {'k':>3} {'procs':>5} {'steps/s':>8} {'pl-steps/s':>10} {'x N0':>5} {'start s':>7} "
          f"{'10-step s':>9} {'proc MB':>7} {'MB/pl':>6} {'jammer MB':>9} {'pl links':>8} {'jam links':>9} "
          f"{'|run-sim|':>9} {'ok':>3}" + (f" {'floor/s':>8} {'x floor':>7}" if args.floor and not floor_skip else ""))
    rows = []
    floors: dict[int, float] = {}
    for N, kk in [(N, kk) for N in Ns for kk in ks]:
        k = players_per_process(with_k(N, SHORT + 1, kk))
        try:
            short, short_wall, _ = one(N, SHORT, out, False, k=kk)
            long, _, peak = one(N, args.steps, out, True, args.detail, k=kk)
        except (RuntimeError, TimeoutError) as e:  # a run that failed outright: say so, go on
            print(f"{N:>4} {k:>3} failed: {e}", flush=True)
            continue
        dt = long.wall_s - short.wall_s
        rate = (args.steps - SHORT) / dt if dt > 0 else float("nan")
        players = {r: v for r, v in peak.items() if r.startswith("player/")}
        top = max(players.values(), key=lambda v: v.get("VmRSS", 0), default={})
        jam = peak.get("jammer", {})
        try:
            diff = sim_equal(N, args.steps, long)
        except Exception as e:  # noqa: BLE001 - a failed run has no estimates
            diff = float("nan")
            print(f"  (N = {N}: no comparison with the simulator: {e})")
        per_player = sum(v.get("VmRSS", 0) for v in players.values()) / 1024 / N
        row = {"N": N, "k": k, "k_asked": kk, "procs": len(players), "player_mb_per_player": per_player,
               "steps_per_s": rate, "player_steps_per_s": N * rate,
               "startup_s": short.startup_s, "short_wall_s": short_wall,
               "player_rss_mb": top.get("VmRSS", 0) / 1024, "player_anon_mb": top.get("RssAnon", 0) / 1024,
               "player_private_mb": max((v.get("Private", 0) for v in players.values()), default=0) / 1024,
               "jammer_private_mb": jam.get("Private", 0) / 1024,
               "jammer_rss_mb": jam.get("VmRSS", 0) / 1024, "player_threads": top.get("Threads"),
               "jammer_threads": jam.get("Threads"),
               "player_links": max((v.get("links", 0) for v in players.values()), default=0),
               "jammer_links": jam.get("links", 0), "launcher_links": peak.get("launcher", {}).get("links", 0),
               "sim_diff": diff, "ok": bool(short.ok and long.ok), "load": os.getloadavg()[0],
               "problems": (short.problems + long.problems)[:3]}
        if args.floor and not floor_skip and N <= args.floor_max:
            if N not in floors:  # the same steps through the bare topology, right after nashnet's run
                from bench_floor import floor

                try:  # N processes to start: its start-up grows with N
                    floors[N] = floor(N, args.steps, tries=2, timeout=60 + 1.5 * N + args.steps / 10)
                except SystemExit as e:
                    print(f"  (N = {N}: the floor did not finish: {e})", flush=True)
                    floors[N] = float("nan")
            row["floor_steps_per_s"] = floors[N]
        rows.append(row)
        row["ratio"] = row["player_steps_per_s"] / rows[0]["player_steps_per_s"] if rows[0]["ok"] else float("nan")
        st = f"{row['startup_s']:.1f}" if row["startup_s"] is not None else "-"
        print(f"{N:>4} {k:>3} {len(players):>5} {rate:>8.1f} {N * rate:>10.0f} {row['ratio']:>5.2f} {st:>7} "
              f"{short_wall:>9.1f} {row['player_rss_mb']:>7.1f} {per_player:>6.1f} {row['jammer_rss_mb']:>9.1f} "
              f"{row['player_links']:>8} "
              f"{row['jammer_links']:>9} {diff:>9.1e} {'yes' if row['ok'] else 'NO':>3}" +
              (f" {row['floor_steps_per_s']:>8.1f} {rate / row['floor_steps_per_s']:>7.2f}"
               if "floor_steps_per_s" in row else ""), flush=True)
        if row["problems"]:
            print(f"  problems: {row['problems']}")
        if args.detail:
            for role in sorted(peak, key=lambda r: (not r.startswith("j"), len(r), r)):
                v = peak[role]
                print(f"  {role:<10} VmRSS {v.get('VmRSS', 0) / 1024:6.1f} MB  RssAnon {v.get('RssAnon', 0) / 1024:6.1f} MB"
                      f"  private {v.get('Private', 0) / 1024:6.1f} MB  threads {v.get('Threads', '-'):>3}"
                      f"  links {v.get('links', 0):>3}  [{v.get('thread_names', '')}]")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    if args.plot and rows:
        plot(rows, args.plot)
        print(f"figure: {args.plot}")


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    Ns = sorted({r["N"] for r in rows})
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for kk in dict.fromkeys(r["k_asked"] for r in rows):  # one line per players_per_process asked
        rs = [r for r in rows if r["k_asked"] == kk]
        x = [r["N"] for r in rs]
        a.plot(x, [r["player_steps_per_s"] for r in rs], "o-", label=f"through the jammer, k = {kk}")
        b.plot(x, [r["player_rss_mb"] for r in rs], "o-", label=f"largest player process, k = {kk}")
        b.plot(x, [r["player_mb_per_player"] for r in rs], "^--", label=f"per player, k = {kk}")
    fl = [r for r in rows if "floor_steps_per_s" in r]
    if fl:
        fx = sorted({r["N"] for r in fl})
        fy = [next(r for r in fl if r["N"] == n)["floor_steps_per_s"] * n for n in fx]
        a.plot(fx, fy, "s:", c="grey", label="the bare topology (per-edge floor)")
    a.set_xscale("log")
    a.set_xlabel("players N")
    a.set_ylabel("player-steps/s (start-up excluded)")
    a.legend()
    b.plot([r["N"] for r in rows], [r["jammer_rss_mb"] for r in rows], "s", c="k", label="jammer")
    b.axhline(40, ls=":", c="grey", label="40 MB")
    b.set_xscale("log")
    b.set_xlabel("players N")
    b.set_ylabel("peak resident set, VmRSS (MB)")
    b.set_ylim(bottom=0)
    b.legend()
    for ax in (a, b):
        ax.set_xticks(Ns, [str(n) for n in Ns])
        ax.minorticks_off()
    load = max(r.get("load", 0.0) for r in rows)
    fig.suptitle(f"bench_scale.py, {time.strftime('%Y-%m-%d')}: load average up to {load:.1f} on {os.cpu_count()} "
                 f"cores{' (rates are noise under load; memory is not)' if load > (os.cpu_count() or 1) else ''}",
                 fontsize=9)
    fig.tight_layout()
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
