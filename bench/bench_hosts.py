"""A run across five hosts through authenticated routers beside the same run on one host.

    sudo python bench/bench_hosts.py [--players 50] [--steps 300] [--hosts 5] [--rounds 3]

Each round runs the scale scenario (energy game, ring with chords, bounded random attacks,
through the jammer, recorded, mTLS and the ACL) three times, in alternating order: across
``--hosts`` network namespaces on a private bridge, one ``nashnet router`` per namespace and
every process a Zenoh client of its own namespace's router (tests/hosts_util.py, as
tests/test_multihost_routers.py runs it); the same routed deployment on one host (loopback, one
router), to tell the routers' share from the hosts'; and on one host by ``nashnet run`` (its
own peer links). Each with N / hosts players per process. The rate is the players' own: steps
from the first player's step 0 to the last player's end (their reports' ``started_ns`` and
``wall_s``), so start-up and shutdown are out of it; "launch s" is launch to the last exit.
Every run must equal the simulator (1e-9). Needs root and iproute2's ``ip`` (the namespaces).
Compare the rates only as ratios within one round: the machine's load moves them all.
"""
import contextlib
import os
import secrets
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(__file__))

from _common import import_tests_helper, parser  # noqa: E402
import nashnet  # noqa: E402
from nashnet.runtime import credentials as cr  # noqa: E402
from nashnet.runtime.launcher import run  # noqa: E402
from nashnet.runtime.zconf import free_ports  # noqa: E402

hosts_util = import_tests_helper("hosts_util")
deploy_util = import_tests_helper("deploy_util")


def routed(N: int, steps: int, k: int, tmp: Path, loopback: bool = False) -> tuple[float, float]:
    """(steps/s, launch s) of one run across ``k`` namespaces, or (``loopback``) of the same
    deployment on this host: one router, every process its client, N / k players per process."""
    sc, scen = hosts_util.scale_scenario(N, steps, tmp)
    creds = cr.generate(tmp / "c", N, router=True)
    run_id = f"bh-{os.getpid()}-{secrets.token_hex(2)}"
    procs = deploy_util.Procs(tmp)
    t0 = time.monotonic()
    with contextlib.ExitStack() as stack:
        if loopback:
            hosts = [hosts_util.Host("h1", "127.0.0.1", None, free_ports(1)[0])]
        else:
            hosts = stack.enter_context(hosts_util.namespaces(k, "10.213.11"))
        try:
            hosts_util.start_routed_run(procs, sc, scen, run_id, hosts, creds, tmp, timeout=300,
                                        per_process=N // k)
            names = [n for n in procs.procs if not n.startswith("router-")]
            codes = procs.wait(names, timeout=600)
            launch = time.monotonic() - t0
        finally:
            procs.stop_all()
    if codes != {n: 0 for n in names}:
        raise SystemExit(f"the routed run failed: {codes}\n{procs.logs()}")
    d = procs.json("coordinator")
    assert d["ok"], d["problems"]
    sim = nashnet.simulate(sc, compare_baseline=False)
    assert deploy_util.rel(d["final_estimates"], sim.final_estimates) < 1e-9
    reports = [procs.json(f"player/{i}") for i in range(1, N + 1)]
    return hosts_util.players_rate(reports, steps), launch


def one_host(N: int, steps: int, k: int, tmp: Path) -> tuple[float, float]:
    """(steps/s, launch s) of ``nashnet run`` (its own peer links on loopback), N / k players a process."""
    sc, _ = hosts_util.scale_scenario(N, steps, tmp, per_process=N // k)
    for attempt in range(3):  # a listener port another run took meanwhile (the launcher's own retries spent)
        t0 = time.monotonic()
        try:
            res = run(sc, out_dir=tmp, record=True, timeout=600)
            break
        except RuntimeError as exc:
            if "Address already in use" not in str(exc) or attempt == 2:
                raise
    launch = time.monotonic() - t0
    assert res.ok, res.problems
    assert deploy_util.rel(res.final_estimates, nashnet.simulate(sc).final_estimates) < 1e-9
    return hosts_util.players_rate((res.reports[f"player/{i}"] for i in range(1, N + 1)), steps), launch


def main():
    ap = parser(__doc__, players=50, steps=300, rounds=3)
    ap.add_argument("--hosts", type=int, default=5, help="namespaces, a router each (default 5)")
    args = ap.parse_args()
    why = hosts_util.why_no_namespaces()
    if why:
        raise SystemExit(f"skipped: {why}")
    N, steps, k = int(args.players), args.steps, args.hosts
    print(f"N = {N}, {steps} steps, {N // k} players per process, through the jammer, recorded, mTLS + ACL; steps/s:")
    print(f"{'round':>5} {f'{k} hosts':>8} {'1 host routed':>14} {'1 host run':>11} {'hosts/run':>10} "
          f"{'routed/run':>11}   launch s (hosts, routed, run)")
    ratios = []
    kinds = {"hosts": lambda d: routed(N, steps, k, d), "routed": lambda d: routed(N, steps, k, d, loopback=True),
             "run": lambda d: one_host(N, steps, k, d)}
    for r in range(1, args.rounds + 1):
        order = list(kinds) if r % 2 else list(reversed(kinds))  # alternate which goes first
        got = {}
        with tempfile.TemporaryDirectory(prefix="nashnet-bench-hosts-") as tmp:
            for kind in order:
                (Path(tmp) / kind).mkdir()
                got[kind] = kinds[kind](Path(tmp) / kind)
        (a, la), (b, lb), (c, lc) = got["hosts"], got["routed"], got["run"]
        ratios.append(a / c)
        print(f"{r:>5} {a:>8.1f} {b:>14.1f} {c:>11.1f} {a / c:>10.2f} {b / c:>11.2f}   {la:.1f}, {lb:.1f}, {lc:.1f}",
              flush=True)
    ratios.sort()
    print(f"median ratio ({k} hosts / one host by nashnet run): {ratios[len(ratios) // 2]:.2f}")


if __name__ == "__main__":
    main()
