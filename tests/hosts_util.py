"""A run across "hosts" through authenticated Zenoh routers, started by hand as each host would
start it (tests/test_multihost_routers.py, bench/bench_scale.py --hosts).

Each host runs one ``nashnet router`` with the run's router certificate, and its share of the
players in one player host process (``python -m nashnet.runtime.child host``, each player still
its own Zenoh session, certificate and ACL identity); the first host also runs the jammer, the
recorder and the coordinator (``nashnet run --attach``). Every participant is a Zenoh *client*
of its own host's router (``-m client -e tls/<its router>``), so it links to nothing else;
the other routers dial the first host's router. What a player sends to the jammer therefore
goes player -> its router -> the first router -> the jammer, and each router holds the run's
ACL for the participants linked to it (docs/security.md, "Behind routers").

Hosts are network namespaces on a private bridge (:func:`namespaces`), or, with no namespace,
this one (loopback, each router on its own port)."""
from __future__ import annotations

import contextlib
import json
import os
import secrets
import shutil
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import nashnet
from nashnet.core.keys import player_role

from deploy_util import NASHNET, base_env

CHILD = [sys.executable, "-m", "nashnet.runtime.child"]
ROUTER_PORT = 7447


@dataclass
class Host:
    name: str
    addr: str  # where its router listens
    netns: str | None = None  # None: this network namespace
    router_port: int = ROUTER_PORT

    @property
    def router(self) -> str:
        return f"tls/{self.addr}:{self.router_port}"


def scale_scenario(N: int, steps: int, tmp: Path, seed: int = 1, per_process: int | None = None):
    """The scale benchmark's scenario (energy game, ring with chords, bounded random attacks),
    written as JSON for the processes: (scenario, path). ``per_process``: its
    ``runtime.players_per_process``, for a run by the launcher on one host."""
    sc = nashnet.scenario_from_dict({
        **({"runtime": {"players_per_process": per_process}} if per_process else {}),
        "name": f"hosts-{N}",
        "game": {"kind": "energy", "a": [1.0] * N, "b": [5.0 * i + 5 for i in range(1, N + 1)], "c": 0.1, "d": 10},
        "graph": {"kind": "ring_chords"},
        "algorithm": {"kappa": 10, "step": 0.01, "duration": steps * 0.01},
        "attack": {"kind": "random", "seed": seed, "N0": 1, "Tf": 2.0, "T0": 0.5, "Ta": 3.0},
    })
    path = Path(tmp) / f"hosts-{N}-{steps}{f'-k{per_process}' if per_process else ''}.json"
    path.write_text(sc.to_json())
    return nashnet.load_scenario(path), path


class NoNamespaces(RuntimeError):
    """The test's namespaces could not be made (the ``ip`` command that failed, and why)."""


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], check=False, capture_output=True, text=True, timeout=20)


def why_no_namespaces() -> str | None:
    """Why this machine cannot make the test's namespaces, or None."""
    if os.geteuid() != 0:
        return "needs root (to create network namespaces)"
    if shutil.which("ip") is None:
        return "needs iproute2 `ip`"
    return None


@contextlib.contextmanager
def namespaces(k: int, subnet: str):
    """``k`` Hosts, each a network namespace: the first holds a bridge (``<subnet>.1``), the
    others hang on it by a veth pair each (``<subnet>.2`` ...); ``lo`` is up everywhere. The
    addresses exist only inside them (nothing in the root namespace, no route out); the
    namespaces go away at the end, whatever happens. Raises NoNamespaces saying what failed."""
    tag = f"nr-{os.getpid()}-{secrets.token_hex(2)}"
    hosts = [Host(f"h{n}", f"{subnet}.{n}", f"{tag}-h{n}") for n in range(1, k + 1)]
    created: list[str] = []
    try:
        for h in hosts:
            r = _ip("netns", "add", h.netns)
            if r.returncode != 0:
                raise NoNamespaces(f"ip netns add failed: {r.stderr.strip()}")
            created.append(h.netns)
        a = hosts[0].netns
        steps = [("-n", a, "link", "add", "br0", "type", "bridge"),
                 ("-n", a, "addr", "add", f"{hosts[0].addr}/24", "dev", "br0"),
                 ("-n", a, "link", "set", "br0", "up")]
        for h in hosts[1:]:
            steps += [("link", "add", "name", f"v{h.name}", "netns", a, "type", "veth", "peer", "name", "eth0",
                       "netns", h.netns),
                      ("-n", a, "link", "set", f"v{h.name}", "master", "br0"),
                      ("-n", a, "link", "set", f"v{h.name}", "up"),
                      ("-n", h.netns, "addr", "add", f"{h.addr}/24", "dev", "eth0"),
                      ("-n", h.netns, "link", "set", "eth0", "up")]
        steps += [("-n", h.netns, "link", "set", "lo", "up") for h in hosts]
        for args in steps:
            r = _ip(*args)
            if r.returncode != 0:
                raise NoNamespaces(f"ip {' '.join(args)} failed: {r.stderr.strip()}")
        yield hosts
    finally:
        for name in created:
            _ip("netns", "del", name)
        left = [n for n in created if n in _ip("netns", "list").stdout.split()]
        assert not left, f"network namespaces left behind: {left}"


def placement(N: int, hosts: list[Host]) -> dict[str, list[str]]:
    """Host name -> the player roles it runs: consecutive ids, as even as N allows."""
    k = len(hosts)
    per = -(-N // k)
    return {h.name: [player_role(i) for i in range(n * per + 1, min(N, (n + 1) * per) + 1)]
            for n, h in enumerate(hosts)}


def peers_of(sc, i: int) -> str:
    nb = sorted(set(sc.graph.in_neighbours(i - 1).tolist()) | set(sc.graph.out_neighbours(i - 1).tolist()))
    return ",".join(["jammer", "recorder"] + [player_role(j + 1) for j in nb])


def start_routed_run(procs, sc, scen: Path, run_id: str, hosts: list[Host], creds, out_dir: Path,
                     timeout: float = 60.0, per_process: int | None = None) -> dict[str, str]:
    """Start a run's every process on ``hosts`` (see the module doc); returns process name -> host
    name. The routers first (the first host's, then the others dialling it), the coordinator last.
    ``per_process``: at most that many players in each player host process (default: a host's
    players all in one)."""
    N = sc.N
    first = hosts[0]
    cred = lambda role: ["--credentials", str(creds.file_for(role))]  # noqa: E731
    client = lambda h: ["-m", "client", "-e", h.router, "--no-multicast-scouting"]  # noqa: E731
    common = ["--scenario", str(scen), "--run", run_id, "--json", "--start-timeout", str(timeout)]
    where: dict[str, str] = {}

    def start(name, host, argv):
        procs.start(name, argv, base_env(), netns=host.netns)
        where[name] = host.name

    for h in hosts:
        start(f"router-{h.name}", h, [*CHILD, "router", *cred("router"), "-l", h.router,
                                      *([] if h is first else ["-e", first.router]), "--no-multicast-scouting"])
    for h in hosts:  # a router that is not up yet is retried, but a client's first dial then waits
        _wait_listening(h, procs, f"router-{h.name}")
    start("recorder", first, [*CHILD, "recorder", *common, "--out", str(out_dir / f"{run_id}.mcap"),
                              "--players", str(N), "--expect", "jammer", "--feed", "tap",
                              "--timeout", str(timeout), *cred("recorder"), *client(first)])
    start("jammer", first, [*CHILD, "jammer", *common, "--tap", "--peers",
                            ",".join([player_role(i) for i in range(1, N + 1)] + ["recorder"]),
                            *cred("jammer"), *client(first)])
    for h in hosts:
        mine = placement(N, hosts)[h.name]
        step = per_process or max(1, len(mine))
        for at in range(0, len(mine), step):
            _start_players(start, h, mine[at:at + step], f"{h.name}{'' if step >= len(mine) else f'-{at // step + 1}'}",
                           sc, common, cred, client, procs.log_dir)
    start("coordinator", first, [*NASHNET, "run", str(scen), "--attach", "--run", run_id, "--json",
                                 "--timeout", str(timeout), "--out", str(out_dir), *cred("launcher"),
                                 *client(first)])
    return where


def _start_players(start, h: Host, roles: list[str], name: str, sc, common, cred, client, log_dir: Path) -> None:
    """One player host process on ``h`` running ``roles``, each player's report, log and exit
    code in ``log_dir/player-<i>.{out,err,rc}`` (where deploy_util.Procs looks for them)."""
    spec = []
    for role in roles:
        i = int(role.split("/")[1])
        safe = role.replace("/", "-")
        spec.append({"role": role, "argv": [*common, "--id", str(i), "--peers", peers_of(sc, i), *cred(role), *client(h)],
                     "out": str(log_dir / f"{safe}.out"), "log": str(log_dir / f"{safe}.err"),
                     "rc": str(log_dir / f"{safe}.rc")})
    if spec:
        (log_dir / f"host-{name}.json").write_text(json.dumps(spec))
        start(f"host-{name}", h, [*CHILD, "host", "--spec", str(log_dir / f"host-{name}.json"), "--name", name])


def _wait_listening(h: Host, procs, name: str, timeout: float = 20.0) -> None:
    """Until ``h``'s router says it listens (``nashnet router`` prints it once its session is open)."""
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if procs.procs[name].poll() is not None:
            raise RuntimeError(f"{name} exited with code {procs.procs[name].poll()}: {procs.stderr(name)}")
        if "listening on" in procs.stdout(name):
            return
        time.sleep(0.05)
    raise TimeoutError(f"{name}: not listening on {h.router} after {timeout:g} s: {procs.stderr(name)}")


def players_rate(reports, steps: int) -> float:
    """Steps/s from the first player's step 0 to the last player's end (its report's
    ``started_ns`` and ``wall_s``): the run's steps without its start-up and shutdown, the same
    measure for a run by the launcher and one across hosts."""
    reports = list(reports)
    t0 = min(r["started_ns"] for r in reports)
    t1 = max(r["started_ns"] + r["wall_s"] * 1e9 for r in reports)
    return steps / ((t1 - t0) / 1e9)


def tcp_peers(pid: int) -> set[str]:
    """Remote IPv4 addresses of the ESTABLISHED TCP connections in pid's network namespace."""
    try:
        with open(f"/proc/{pid}/net/tcp") as f:
            lines = f.read().splitlines()[1:]
    except OSError:
        return set()
    out = set()
    for ln in lines:
        f = ln.split()
        if f[3] == "01":
            out.add(socket.inet_ntoa(bytes.fromhex(f[2].split(":")[0])[::-1]))
    return out


# ------------------------------------------------------------------ a forger behind a router

def forger_argv(creds_file: Path, router: str, scen: Path, run_id: str) -> list[str]:
    """A process holding a *player's* valid certificate, a client of ``router``, that puts
    forgeries for other roles every 10 ms until stopped (``python tests/hosts_util.py forge``)."""
    return [sys.executable, str(Path(__file__).resolve()), "forge", str(creds_file), router, str(scen), run_id]


def _forge(creds_file: str, router: str, scen: str, run_id: str) -> int:
    """Put well-formed messages that would change the run if they arrived: player 1's estimate,
    player 3's, a bundle for player 1 (the jammer's key), player 1's report, a start, a flag of
    player 1's. Prints ``forged N heard M`` once a second: M, the run's out/* it hears, shows it
    was linked into the run (so what it forged was refused, not lost)."""
    import signal
    import time

    import numpy as np
    import zenoh

    from nashnet.core import wire
    from nashnet.core.keys import Keys
    from nashnet.runtime import credentials as cr
    from nashnet.runtime import zconf

    sc = nashnet.load_scenario(scen)
    c = zenoh.Config()
    for k, v in (("mode", '"client"'), ("connect/endpoints", json.dumps([router])),
                 ("scouting/multicast/enabled", "false")):
        c.insert_json5(k, v)
    me = cr.load(creds_file)
    zconf.secure(c, me)
    deadline = time.monotonic() + 30
    while True:  # a client fails at once while its router is not listening yet: started beside it, retry
        try:
            s = zenoh.open(c)
            break
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)
    keys, N, x = Keys(run_id, sc.N), sc.N, np.full(sc.game.n, 1e3)
    heard = [0]
    sub = s.declare_subscriber(f"{keys.prefix}/out/*", lambda _s: heard.__setitem__(0, heard[0] + 1))  # noqa: F841
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    psi = np.zeros(N, np.int8)
    est = lambda src, k: wire.Estimate(run=run_id, src=src, k=k, t=k * sc.law.h, x=x, psi_in=psi,  # noqa: E731
                                       psi_out=psi)
    n, k, said = 0, 0, time.monotonic()
    while not stop:
        kk = k % sc.steps
        for key, payload in ((keys.out(1), est(1, kk).encode()), (keys.out(3), est(3, kk).encode()),
                             (f"{keys.prefix}/in/1", wire.Bundle(run=run_id, dst=1, k=kk, est=(est(2, kk),),
                                                                 jam=(5,)).encode()),
                             (keys.report("player/1"), wire.Report(run=run_id, role="player/1",
                                                                   data={"final": x.tolist(), "sent": 1}).encode()),
                             (keys.start(), wire.Start(run=run_id, epoch_ns=time.time_ns(),
                                                       data={"steps": sc.steps, "scenario": "0" * 16}).encode()),
                             (f"{keys.prefix}/flag/1/2", wire.Flag(run=run_id, src=1, dst=2, k=kk, psi=1).encode())):
            s.put(key, payload, congestion_control=zenoh.CongestionControl.DROP)
            n += 1
        k += 1
        if time.monotonic() - said > 1.0:
            print(f"forged {n} heard {heard[0]}", flush=True)
            said = time.monotonic()
        time.sleep(0.01)
    print(f"forged {n} heard {heard[0]}", flush=True)
    s.close()
    return 0


if __name__ == "__main__":
    if sys.argv[1:2] == ["forge"]:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        sys.exit(_forge(*sys.argv[2:6]))
    sys.exit("usage: python tests/hosts_util.py forge CREDENTIALS ROUTER SCENARIO RUN")
