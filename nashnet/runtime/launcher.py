"""``nashnet run`` and ``nashnet demo``: spawn every player, the jammer and the recorder as
local processes on loopback, start them together, watch, collect, summarise, clean up.

Every child runs in its own process group (``process_group=0``) and is stopped, group
and all, whatever happens: normal end, error, Ctrl-C or SIGTERM to the launcher. The children
stay in the launcher's session: a new session per child (``start_new_session``) also puts each in
a scheduler autogroup of its own where the kernel has autogroups on (most Linux distributions),
and N + 2 autogroups sharing two cores made a lockstep run measurably slower than one does
(docs/performance.md, CHANGELOG.md). Ports are
free ones chosen at start, so two runs on one machine never collide.

The launcher does not listen to ``out/*`` (a second destination for every put cost the
players ~15 %): the run's error curve and ``time_to_tol`` come from the trajectory each player
reports at the end, and the progress line from the players' status messages (x(k) every
steps/50 steps)."""
from __future__ import annotations

import asyncio
import json
import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import settings
from ..core import wire
from ..core.keys import Keys, new_run_id, player_role
from ..core.scenario import Scenario
from . import checks, credentials, door, orphan, zconf
from .door import wait_for_roles

REPORT_GRACE_S = 10.0  # after every child exited 0, how long its report may still take to arrive


@dataclass
class RunResult:
    """``nashnet run``: JSON keys plus the arrays."""

    scenario: str
    algorithm: str
    run: str
    ne: list
    final_estimates: list
    relative_error: float
    time_to_tol: float | None
    steps: int
    tol: float
    messages: dict
    mcap: str | None
    edges: list
    ok: bool
    problems: list
    wall_s: float
    steps_per_s: float
    mode: str
    detection: str
    security: str = "insecure"  # "mtls+acl": fresh per-run certificates and the run's access control
    notes: list = field(default_factory=list)  # worth saying, not a failure (a realtime rate not kept)
    startup_s: float | None = None  # launch to step 0 (the last player's), lockstep only
    reports: dict = field(repr=False, default_factory=dict)
    error: np.ndarray = field(repr=False, default=None)  # NaN where a step was not seen whole
    baseline: "RunResult | None" = None
    switching: str = "global"  # when the resilient law switches (the baseline never does)

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("scenario", "algorithm", "switching", "run", "ne", "final_estimates",
                                           "relative_error", "time_to_tol", "steps", "tol", "messages",
                                           "mcap", "edges", "ok", "problems", "wall_s", "steps_per_s",
                                           "mode", "detection", "startup_s", "security", "notes")}
        for role, rep in self.reports.items():
            if role.startswith("player/") and "tick_jitter_ms" in rep:
                d.setdefault("realtime", {})[role] = {k: rep.get(k) for k in ("tick_jitter_ms", "data_age_ms", "ticks_late")}
        if self.baseline is not None:
            d["baseline"] = self.baseline.to_dict()
        return d


class ErrorTracker:
    """Per-step ||x - 1 (x) x*||^2 accumulated over the players' estimates."""

    def __init__(self, x_star: np.ndarray, N: int, steps: int):
        self.x_star, self.N, self.steps = x_star, N, steps
        self.sq = np.zeros(steps + 1)
        self.count = np.zeros(steps + 1, np.int32)
        self.last_complete = -1
        self.lock = threading.Lock()
        self.denom = max(math.sqrt(N) * float(np.linalg.norm(x_star)), 1e-300)

    def add(self, k: int, x: np.ndarray) -> None:
        if 0 <= k <= self.steps:
            d = x - self.x_star
            with self.lock:
                self.sq[k] += float(d @ d)
                self.count[k] += 1
                if self.count[k] == self.N and k > self.last_complete:
                    self.last_complete = k

    def add_trajectory(self, traj: np.ndarray) -> None:
        """One player's x(0), x(1), ... (rows)."""
        m = min(len(traj), self.steps + 1)
        d = traj[:m] - self.x_star
        with self.lock:
            self.sq[:m] += np.einsum("ij,ij->i", d, d)
            self.count[:m] += 1

    def curve(self) -> np.ndarray:
        err = np.sqrt(self.sq) / self.denom
        err[self.count != self.N] = np.nan
        return err

    def latest(self):
        k = self.last_complete
        return (k, math.sqrt(self.sq[k]) / self.denom) if k >= 0 else (None, None)


class Children:
    """The spawned processes; each in its own process group, all stopped on exit. A process is
    one role, or a player host holding several players (``spawn_host``); ``poll`` and ``tail``
    answer per role either way."""

    def __init__(self, log_dir: Path, prefix: str = ""):
        self.procs: dict[str, subprocess.Popen] = {}  # a role, or a host's name (``host/<h>``)
        self.creds = None  # RunCredentials: each child gets its own role's file, and nobody else's
        self.logs: dict[str, Path] = {}
        self.outs: dict[str, Path] = {}  # each child's stdout (its --json report)
        self.held: dict[str, list[str]] = {}  # host name -> the roles it runs
        self.host_of: dict[str, str] = {}  # hosted role -> its host's name
        self.rcs: dict[str, Path] = {}  # hosted role -> the file its host writes its exit code to
        self.log_dir, self.prefix = log_dir, prefix

    def _file(self, role: str, suffix: str) -> Path:
        return self.log_dir / (self.prefix + role.replace("/", "-") + suffix)

    def spawn(self, role: str, argv: list[str], env=None) -> None:
        log = self._file(role, ".log")
        self.logs[role] = log
        env = {**(env or os.environ), orphan.ENV: str(os.getpid())}  # children stop when we are gone
        if self.creds is not None and role not in self.held:
            env[credentials.ENV] = str(self.creds.file_for(role))
        # stdout to a file, never a pipe: a pipe nobody reads until the end fills at 64 KiB and
        # blocks the child in the middle of printing its report (the reports travel over Zenoh)
        out = log.with_suffix(".out")
        self.outs[role] = out
        with open(log, "wb") as fh, open(out, "wb") as fo:
            self.procs[role] = subprocess.Popen(argv, stdout=fo, stderr=fh, stdin=subprocess.DEVNULL,
                                                process_group=0, env=env)

    def spawn_host(self, name: str, players: dict[str, list[str]], base: list[str], env=None) -> None:
        """One process running ``players`` (role -> its ``nashnet player`` arguments), each with
        its own credentials file (``--credentials``), report, log and exit code
        (nashnet.runtime.host)."""
        spec = []
        for role, argv in players.items():
            self.logs[role], self.outs[role], self.rcs[role] = (self._file(role, s) for s in (".log", ".out", ".rc"))
            if self.creds is not None:
                argv = [*argv, "--credentials", str(self.creds.file_for(role))]
            spec.append({"role": role, "argv": argv, "out": str(self.outs[role]), "log": str(self.logs[role]),
                         "rc": str(self.rcs[role])})
            self.host_of[role] = name
        self.held[name] = list(players)
        spec_file = self._file(name, ".json")
        spec_file.write_text(json.dumps(spec))
        self.spawn(name, [*base, "host", "--spec", str(spec_file), "--name", name.split("/")[-1]], env)

    def poll(self) -> dict[str, int | None]:
        """Exit code per role (a hosted player's as its host wrote it, else its host's once the
        host has exited), None while running."""
        codes = {}
        for name, p in self.procs.items():
            code = p.poll()
            if name not in self.held:
                codes[name] = code
                continue
            for role in self.held[name]:
                codes[role] = self._own_rc(role)
                if codes[role] is None and code is not None:
                    codes[role] = code if code != 0 else 1  # a host that ended without its player's code
        return codes

    def _own_rc(self, role: str) -> int | None:
        try:
            return int(self.rcs[role].read_text())
        except (OSError, ValueError):
            return None

    def exit_line(self, role: str, code: int, when: str = "") -> str:
        """Why ``role`` ended with ``code``: its own exit, or (no code of its own) its host's end,
        naming every player the host held and how each ended."""
        host = self.host_of.get(role)
        if host is None or self._own_rc(role) is not None:
            return f"{role} exited with code {code}{when}: {self.tail(role)}"
        held, log = self.held[host], self.logs[host]
        ended = [f"{r} had exited with code {self._own_rc(r)}" for r in held if self._own_rc(r) is not None]
        try:
            lines = log.read_text(errors="replace").strip().splitlines()
        except OSError:
            lines = []
        said = " | ".join(lines[-5:]) if lines else f"its log {log} is empty"
        return (f"player host {host} ({', '.join(held)}) {_how_ended(self.procs[host].poll())}{when}, "
                f"{'; '.join(ended) + ', the others with it' if ended else 'before any of its players ended'}: {said}")

    def stop(self, grace: float = 3.0) -> None:
        live = [p for p in self.procs.values() if p.poll() is None]
        for p in live:
            _signal_group(p, signal.SIGTERM)
        deadline = time.monotonic() + grace
        for p in live:
            try:
                p.wait(max(0.05, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for p in self.procs.values():
            # the group may hold grandchildren (a Rerun viewer): kill it whatever the leader did
            _signal_group(p, signal.SIGKILL)
            try:
                p.wait(1.0)
            except subprocess.TimeoutExpired:
                pass

    def output(self, role: str) -> str:
        try:
            return self.outs[role].read_text(errors="replace")
        except (KeyError, OSError):
            return ""

    def tail(self, role: str, n: int = 5) -> str:
        """The last lines of the child's log, or (never an empty tail) what is known without them;
        a hosted player with an empty log: its host's."""
        log = self.logs.get(role)
        try:
            lines = log.read_text(errors="replace").strip().splitlines() if log else []
        except OSError:
            lines = []
        if lines:
            return " | ".join(lines[-n:])
        if role in self.host_of:
            return self.tail(self.host_of[role], n)
        code = self.procs[role].poll() if role in self.procs else None
        how = (f"killed by signal {-code} ({signal.Signals(-code).name})" if code is not None and code < 0
               and -code in signal.valid_signals() else "it printed nothing")
        return f"{how}; its log {log} is empty" if log else how


def _how_ended(code: int | None) -> str:
    if code is None:
        return "is still running"
    if code < 0 and -code in signal.valid_signals():
        return f"was killed by signal {-code} ({signal.Signals(-code).name})"
    return f"exited with code {code}"


def _signal_group(p: subprocess.Popen, sig) -> None:
    try:
        os.killpg(p.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def _scenario_file(sc: Scenario, run_dir: Path) -> Path:
    """The file the children load: the original TOML if unchanged, else the JSON form."""
    if sc.path and sc.text is not None and Path(sc.path).exists():
        return Path(sc.path).resolve()
    p = run_dir / "scenario.json"
    p.write_text(sc.to_json())
    return p


def _progress_line(label, k, steps, err, denied, enabled):
    if not enabled:
        return
    frac = (k + 1) / steps if k is not None else 0.0
    e = f" err {err:.2e}" if err is not None else ""
    sys.stderr.write(f"\r{label} [{'#' * int(30 * frac):<30}] step {0 if k is None else k}/{steps}{e} "
                     f"denied {denied}\x1b[K")
    sys.stderr.flush()


class _Hearing:
    """What the coordinator hears during a run: reports, progress, attack events and liveliness,
    each handed from Zenoh's thread to the loop, and what that says about the run."""

    def __init__(self, sc: Scenario, run_id: str, keys: Keys, roles: list[str]):
        self.sc, self.run_id, self.keys, self.roles = sc, run_id, keys, roles
        self.loop = asyncio.get_running_loop()
        self.progress = ErrorTracker(sc.x_star, sc.N, sc.steps)
        self.first_reports = checks.Reports()
        self.reports = self.first_reports.first  # role -> its first report; later ones are counted, not used
        self.rejected = wire.RejectCounter()
        self.jam_denied = 0  # edges denied now, by the jammer's on/off events
        self.all_in = asyncio.Event()
        self.gone: dict[str, float] = {}  # role -> when its liveliness token went away
        self._alive_key = {keys.alive(r): r for r in roles}
        self.subs: list = []

    def listen(self, session) -> None:
        keys, on_loop = self.keys, self._on_loop
        self.subs += [door.subscribe(session, keys.report_any(), on_loop(self._on_report)),
                      door.subscribe(session, keys.status_any(), on_loop(self._on_status)),
                      door.subscribe(session, f"{keys.prefix}/jam/*/*", on_loop(self._on_attack)),
                      door.watch_alive(session, keys.alive_any(), self._on_alive)]

    def close(self) -> None:
        for s in self.subs:
            try:
                s.undeclare()
            except Exception:  # noqa: BLE001
                pass

    def _on_loop(self, fn):
        call = self.loop.call_soon_threadsafe

        def cb(key, payload):  # Zenoh thread
            try:
                call(fn, key, payload)
            except RuntimeError:  # loop closed
                pass
        return cb

    def _on_status(self, key, payload):  # progress only: x(k) of each player every steps/50
        rec = wire.safe_decode(payload, self.rejected, run=self.run_id, key=key)
        x = rec.data.get("x") if isinstance(rec, wire.Status) and rec.role.startswith("player/") else None
        if type(x) is list and len(x) == self.sc.game.n and all(type(v) is float for v in x):
            self.progress.add(rec.k, np.asarray(x))

    def _on_report(self, key, payload):
        rec = wire.safe_decode(payload, self.rejected, run=self.run_id, key=key)
        if isinstance(rec, wire.Report) and self.first_reports.add(rec.role, rec.data):
            if all(r in self.reports for r in self.roles):
                self.all_in.set()

    def _on_alive(self, key, alive):  # Zenoh thread
        # a participant that goes away before its report has died (or was stopped)
        role = self._alive_key.get(key)
        if role is not None and not alive:
            self.loop.call_soon_threadsafe(self.gone.setdefault, role, time.monotonic())

    def _on_attack(self, key, payload):
        rec = wire.safe_decode(payload, self.rejected, run=self.run_id, key=key)
        if isinstance(rec, wire.AttackEvent):
            self.jam_denied += 1 if rec.on else -1

    def failure(self) -> str | None:
        """Why the run has failed by what was heard, or None."""
        gave_up = [(r, d["error"]) for r, d in self.reports.items() if d.get("error")]
        if gave_up:
            return f"{gave_up[0][0]} gave up: {gave_up[0][1]}"
        vanished = [r for r, t in self.gone.items() if r not in self.reports and time.monotonic() - t > 2.0]
        if vanished:  # 2 s of grace: its report may still be in flight
            return (f"{vanished[0]} went away (its liveliness token was dropped) before it "
                    f"reported: it crashed or was stopped; see its own output")
        return None


def _spawn_all(sc: Scenario, children: Children, *, run_id: str, scen_file: Path, roles: list[str],
               all_roles: list[str], ports: list[int], seed: str, record: bool, rerun: str,
               mcap_path: Path | None, timeout: float, python: str) -> None:
    """The recorder, the jammer and the players, each a child process. Links follow the run's
    topology (zconf.local_links): each child dials the launcher and whom it talks to, and connects
    to nobody gossip tells it of; NASHNET_LINKS=mesh: every child links to every other. Scouting
    delay 0: zenoh.open would otherwise wait 500 ms for gossip; the liveliness barrier is what
    tells a participant that its peers are there."""
    N, rt = sc.N, sc.runtime
    mesh = zconf.links_layout() == "mesh"
    nbrs = {player_role(i + 1): [player_role(j + 1) for j in set(sc.graph.in_neighbours(i).tolist())
                                 | set(sc.graph.out_neighbours(i).tolist())] for i in range(N)}
    dials = zconf.local_links(nbrs, rt.jammer, record)
    port_of = dict(zip(all_roles, ports[1:]))

    def zargs(role):
        eps = [seed] + ([] if mesh else [zconf.loopback_endpoint(port_of[r]) for r in dials[role]])
        return ["-m", "peer", "-l", zconf.loopback_endpoint(port_of[role]), *[a for e in eps for a in ("-e", e)],
                "--no-multicast-scouting", "--cfg", "scouting/delay:0",
                *([] if mesh else ["--cfg", zconf.NO_AUTOCONNECT, "--cfg", zconf.FAST_RETRY])]
    base = [python, "-m", "nashnet.runtime.child"]  # `nashnet <cmd>` without the whole CLI's imports
    common = ["--scenario", str(scen_file), "--run", run_id, "--json", "--start-timeout", str(timeout)]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    # a recorded run's jammer mirrors the hot traffic to the recorder in batches (one put per
    # 20 ms instead of a second destination for every put); NASHNET_RECORD_FEED=direct: the A/B
    tap = record and rt.jammer and settings.get().record_feed == "tap"
    if record:
        children.spawn("recorder", base + ["recorder", *common, "--out", str(mcap_path), "--rerun", rerun,
                                           "--feed", "tap" if tap else "direct",
                                           *[a for r in roles for a in ("--expect", r)], *zargs("recorder")], env)
    # who waits for whom before step 0: everyone it sends to must be known to it
    rec_role = ["recorder"] if record else []
    if rt.jammer:
        peers = ",".join([player_role(i) for i in range(1, N + 1)] + rec_role)
        children.spawn("jammer", base + ["jammer", *common, "--peers", peers, *(["--tap"] if tap else []),
                                         *zargs("jammer")], env)
    players = {}
    for i in range(1, N + 1):
        nb = sorted(set(sc.graph.in_neighbours(i - 1).tolist()) | set(sc.graph.out_neighbours(i - 1).tolist()))
        peers = ",".join((["jammer"] if rt.jammer else []) + rec_role + [player_role(j + 1) for j in nb])
        players[player_role(i)] = [*common, "--id", str(i), "--peers", peers, *zargs(player_role(i))]
    k = players_per_process(sc)
    if k == 1:
        for role, argv in players.items():
            children.spawn(role, base + ["player", *argv], env)
        return
    roles_ = list(players)
    for h, at in enumerate(range(0, N, k), 1):  # consecutive ids: host h holds players (h-1)k+1 .. hk
        children.spawn_host(f"host/{h}", {r: players[r] for r in roles_[at:at + k]}, base, env)


AUTO_ONE_UP_TO = 10  # "auto": one player per process up to this N (docs/performance.md, "Player hosts")
# ... and past it, the players spread over this many host processes; 0: no hosts unless asked.
AUTO_HOSTS = 4


def players_per_process(sc: Scenario) -> int:
    """How many players a local run puts in each OS process: ``runtime.players_per_process``,
    or for "auto" one while N <= AUTO_ONE_UP_TO or AUTO_HOSTS is 0, else ceil(N / AUTO_HOSTS)."""
    k = sc.runtime.players_per_process
    if k is None:
        k = 1 if sc.N <= AUTO_ONE_UP_TO or not AUTO_HOSTS else math.ceil(sc.N / AUTO_HOSTS)
    return max(1, min(k, sc.N))


def _ready_roles(roles: list[str]) -> list[str]:
    """Who declares a ready token (Node.wait_start): everyone but the recorder, which only listens."""
    return [r for r in roles if r != "recorder"]


async def _barrier(session, keys: Keys, roles: list[str], children: Children, timeout: float) -> None:
    """Every participant's liveliness token, then the ready token of each that steps or relays
    (it has seen its peers' tokens): only then may the start go out (docs/protocol.md, "Start-up").
    A child that exits meanwhile fails the run."""
    deadline = time.monotonic() + timeout
    for kind, want in (("alive", roles), ("ready", _ready_roles(roles))):
        barrier = asyncio.ensure_future(wait_for_roles(session, keys, want, max(0.1, deadline - time.monotonic()),
                                                       kind=kind))
        while not barrier.done():
            await asyncio.sleep(0.05)
            dead = {r: c for r, c in children.poll().items() if c is not None}
            if dead:
                barrier.cancel()
                r, c = next(iter(dead.items()))
                raise RuntimeError(children.exit_line(r, c, " before the start"))
        barrier.result()


async def _watch(sc: Scenario, hearing: _Hearing, children: Children, say_start, *, timeout: float,
                 progress: bool, label: str) -> int:
    """From the start to the last report: progress, failures heard, child exits, the overall
    timeout; the start said again to a child that missed it. Returns how often it was said."""
    steps, rt = sc.steps, sc.runtime
    show = progress and sys.stderr.isatty()
    deadline = time.monotonic() + timeout + (steps / rt.rate_hz if rt.mode == "realtime" else 0)
    t_go, resent, start_count = time.perf_counter(), 0.0, 1
    while not hearing.all_in.is_set():
        await asyncio.sleep(0.1)
        k, err = hearing.progress.latest()
        _progress_line(label, k, steps, err, max(hearing.jam_denied, 0), show)
        why = hearing.failure()
        if why:
            raise RuntimeError(why)
        status = children.poll()
        failed = {r: c for r, c in status.items() if c not in (None, 0)}
        if failed:
            r, c = next(iter(failed.items()))
            raise RuntimeError(children.exit_line(r, c))
        if status and all(c == 0 for c in status.values()):
            # each child sent its report before it exited, but a loaded launcher may still
            # have it queued behind thousands of estimates: wait for it, not a fixed time
            try:
                await asyncio.wait_for(hearing.all_in.wait(), REPORT_GRACE_S)
            except asyncio.TimeoutError:
                pass
            break
        if k is None and time.monotonic() - resent > 1.0 and time.perf_counter() - t_go > 1.0:
            say_start()  # a child that joined the barrier late missed the start: say it again
            start_count += 1
            resent = time.monotonic()
        if time.monotonic() > deadline:
            raise TimeoutError(f"run did not finish within {timeout:g} s; "
                               f"still running: {[r for r, c in status.items() if c is None]}")
    if show:
        sys.stderr.write("\r\x1b[K")
    return start_count


async def _run_async(sc: Scenario, *, run_id: str, run_dir: Path, record: bool, rerun: str,
                     tol: float, timeout: float, progress: bool, label: str, python: str,
                     attach: bool = False, zenoh_config=None, seed_port: int | None = None,
                     insecure: bool = False) -> RunResult:
    """Spawn and coordinate a run, or (``attach``) only coordinate processes started
    elsewhere -- containers, other hosts -- over the given Zenoh config."""
    launch_ns = time.time_ns()
    N, steps, rt = sc.N, sc.steps, sc.runtime
    keys = Keys(run_id, N)
    scen_file = _scenario_file(sc, run_dir)
    roles = [player_role(i) for i in range(1, N + 1)] + (["jammer"] if rt.jammer else [])
    all_roles = roles + (["recorder"] if record else [])
    ports = zconf.free_ports(len(all_roles) + 1)
    if seed_port:
        ports[0] = seed_port
    seed = zconf.loopback_endpoint(ports[0])
    # a baseline run beside the resilient one (--compare-baseline) has its own CA, so neither
    # run's record loses the CA that pins its signature (replay --check --ca)
    creds = None if insecure or attach else credentials.generate(
        run_dir, N, credentials.DIR_NAME if sc.law.kind == "resilient" else f"{sc.law.kind}-{credentials.DIR_NAME}")
    session = door.open_session(zenoh_config if attach else
                                zconf.loopback_config(ports[0], scouting_delay_ms=0,
                                                      creds=creds and creds.role("launcher")))
    # The coordinator's own token: participants that see it go before they have reported stop
    # (Node._abandon), so a failed or killed coordinator does not leave them waiting.
    coordinator_token = door.declare_alive(session, keys, "launcher")
    children = Children(run_dir, prefix="" if sc.law.kind == "resilient" else f"{sc.law.kind}-")
    children.creds = creds
    mcap_path = run_dir / f"{sc.name}-{sc.law.kind}.mcap" if record else None
    hearing = _Hearing(sc, run_id, keys, all_roles)
    reports = hearing.reports
    try:
        hearing.listen(session)
        if not attach:  # else the participants were started elsewhere
            _spawn_all(sc, children, run_id=run_id, scen_file=scen_file, roles=roles, all_roles=all_roles,
                       ports=ports, seed=seed, record=record, rerun=rerun, mcap_path=mcap_path,
                       timeout=timeout, python=python)
        await _barrier(session, keys, all_roles, children, timeout)
        epoch = time.time_ns() + 300_000_000  # 0.3 s ahead: every realtime player starts in step
        start = wire.Start(run=run_id, epoch_ns=epoch, data={
            "steps": steps, "scenario": sc.digest(), "schedule": sc.schedule_digest(steps)}).encode()
        start_pub = door.declare_block_publisher(session, keys.start())
        start_pub.put(start)
        t_go = time.perf_counter()
        start_count = await _watch(sc, hearing, children, lambda: start_pub.put(start), timeout=timeout,
                                   progress=progress, label=label)
        # processes exit by themselves after reporting; the recorder once its file is written
        # (a json record is made from the run's wire bytes after the run: recorder/process.py)
        for role, p in children.procs.items():
            try:
                await asyncio.get_running_loop().run_in_executor(None, p.wait, max(15.0, timeout) if role == "recorder" else 15)
            except subprocess.TimeoutExpired:
                pass
        codes = children.poll()
        wall = time.perf_counter() - t_go
    except (RuntimeError, TimeoutError) as exc:
        # a run that stops early: what the reports in so far refused is part of why
        seen = checks.security_problems(reports, insecure=creds is None)
        if creds is None and "gave up" in str(exc):
            seen.append("(an --insecure run: anyone on its network can publish a participant's report)")
        if seen:
            raise type(exc)(f"{exc}; " + "; ".join(seen)) from None
        raise
    finally:
        hearing.close()
        children.stop()
        try:
            coordinator_token.undeclare()
        except Exception:  # noqa: BLE001
            pass
        door.close(session)
    if attach and record:
        mcap_path = reports.get("recorder", {}).get("path")
    res = _summarise(sc, run_id, reports, codes, ErrorTracker(sc.x_star, N, steps), tol, mcap_path, wall, record,
                     start_count)
    res.security = "mtls+acl" if creds is not None else "insecure"
    res.problems += hearing.first_reports.problems() + checks.jam_notice_problems(res.edges, rt.detection, rt.jammer)
    res.problems += checks.security_problems(reports, insecure=creds is None)
    _judge(res, sc, reports, tol)
    started = [r.get("started_ns") for role, r in reports.items() if role.startswith("player/")]
    if started and None not in started and not attach:
        res.startup_s = (max(started) - launch_ns) / 1e9
    return res


def _judge(res: RunResult, sc: Scenario, reports: dict, tol: float) -> None:
    """The simulator's divergence rule on the error curve, a realtime run's lateness, and ok."""
    err = res.error
    if err is not None and len(err) and math.isfinite(err[0]):
        from ..api import divergence_bound, divergence_message

        over = np.flatnonzero(err > divergence_bound(err[0]))  # nan (a step not seen whole) is not over
        if len(over):
            res.problems.insert(0, divergence_message(err, int(over[0]), sc.law.h))
    late = checks.realtime_rate(reports, sc.steps, sc.runtime.rate_hz)
    if late and not res.relative_error < tol:  # not converged, and the machine is why it may not have
        res.problems += late
    else:
        res.notes += late  # converged all the same: said, not failed
    res.ok = not res.problems
    res.messages["rejected_by"] = checks.rejected_by(reports)


def _check_recorded(recorded: dict, reports: dict, start_count: int, tap: dict | None = None) -> list[str]:
    """The MCAP holds exactly what was sent on each key: every participant's own count of
    what it published (its report's ``published``) against the recorder's count per key.
    ``tap``: the recorder's count of the jammer's taps (not written as such: their items are),
    checked against the jammer's count of the taps it put."""
    recorded, problems = dict(recorded), []
    jammer_taps = [k for k in (reports.get("jammer") or {}).get("published", {}) if k.endswith("/tap/jammer")]
    if tap is not None:
        if not jammer_taps and "jammer" in reports:
            problems.append("the recorder took out/* and in/* from the jammer's tap (--feed tap), but the jammer "
                            "did not tap: start it with --tap, or the recorder without --feed tap")
        for key in jammer_taps:
            recorded[key] = tap.get("messages", 0)
    elif jammer_taps:
        problems.append("the jammer tapped (--tap) but the recorder subscribed to everything (no --feed tap), so "
                        "the MCAP holds the taps beside the messages in them: start both with, or both without")
    sent: dict[str, int] = {}
    for role, rep in reports.items():
        if role != "recorder":
            for key, n in rep.get("published", {}).items():
                sent[key] = sent.get(key, 0) + n
    for key in sorted(set(sent) | set(recorded)):
        kind = key.split("/")[2] if key.count("/") >= 2 else ""
        if kind == "report" or key.endswith("/status/recorder"):
            continue  # reports cross in flight with the recorder's own end; checked by presence
        want = start_count if key.endswith("/ctl/start") else sent.get(key, 0)
        got = recorded.get(key, 0)
        if got != want:
            problems.append(f"{key}: sent {want}, recorded {got}")
    return problems


def _summarise(sc, run_id, reports, codes, tracker, tol, mcap_path, wall, record,
               start_count=1) -> RunResult:
    N, steps = sc.N, sc.steps
    problems = [f"{r} exited with code {c}" for r, c in codes.items() if c != 0]
    finals = []
    for i in range(1, N + 1):
        rep = reports.get(player_role(i))
        if rep is None:
            problems.append(f"no report from {player_role(i)}")
            finals.append([math.nan] * sc.game.n)
            continue
        finals.append(rep["final"])
        traj = rep.get("trajectory")
        n = sc.game.n
        if type(traj) is bytes and len(traj) % (8 * n) == 0 and len(traj) <= 8 * n * steps:
            tracker.add_trajectory(np.frombuffer(traj, np.float64).reshape(-1, n))
        else:
            problems.append(f"{player_role(i)}: its report has no usable trajectory")
        tracker.add(steps, np.asarray(rep["final"], float))
    err = tracker.curve()
    final_err = float(err[steps]) if not math.isnan(err[steps]) else math.nan
    below = np.flatnonzero(err < tol)
    ttt = float(below[0] * sc.law.h) if len(below) else None

    # every count adds up, per edge: sent(j) = forwarded + dropped, forwarded = received by i
    jam = reports.get("jammer", {})
    edges, sent_total, delivered, dropped, notices, lost, late = [], 0, 0, 0, 0, 0, 0
    for i in range(1, N + 1):
        rep = reports.get(player_role(i), {})
        sent_total += rep.get("sent", 0)
    for i, j in sc.edge_index():
        ri, rj = reports.get(player_role(i), {}), reports.get(player_role(j), {})
        sent = rj.get("sent")
        recv = ri.get("received", {}).get(str(j))
        ntc = ri.get("jam_notices", {}).get(str(j), 0)
        e = {"edge": [i, j], "sent": sent, "received": recv, "jam_notices": ntc,
             "lost": ri.get("lost", {}).get(str(j), 0), "late": ri.get("late", {}).get(str(j), 0)}
        if sc.runtime.jammer:
            e.update(jammer_received=jam.get("received", {}).get(f"{i},{j}"),
                     forwarded=jam.get("forwarded", {}).get(f"{i},{j}"),
                     dropped=jam.get("dropped", {}).get(f"{i},{j}"))
            if None not in (sent, e["forwarded"], e["dropped"]) and sent != e["forwarded"] + e["dropped"]:
                problems.append(f"edge [{i}, {j}]: sent {sent} != forwarded {e['forwarded']} + dropped {e['dropped']}")
            if None not in (recv, e["forwarded"]) and recv != e["forwarded"]:
                problems.append(f"edge [{i}, {j}]: forwarded {e['forwarded']} != received {recv}")
            dropped += e["dropped"] or 0
        elif None not in (sent, recv) and sent != recv:
            problems.append(f"edge [{i}, {j}]: sent {sent} != received {recv}")
        delivered += recv or 0
        notices += ntc
        lost += e["lost"]
        late += e["late"]
        edges.append(e)
    messages = {"sent": sent_total, "edge_sent": sum(e["sent"] or 0 for e in edges),
                "delivered": delivered, "dropped": dropped, "jam_notices": notices,
                "lost": lost, "late": late,
                "rejected": sum(r["rejected"].get("total", 0) for r in reports.values()
                                if isinstance(r.get("rejected"), dict))}
    if record:
        rec = reports.get("recorder")
        if rec is None:
            problems.append("no report from the recorder")
        messages["recorded"] = None if rec is None else rec.get("total")
        if rec is not None:
            messages["recorded_est"] = rec.get("est_out")
            problems += _check_recorded(rec.get("counts", {}), reports, start_count, rec.get("tap"))
    algorithm = sc.law.label
    return RunResult(scenario=sc.name, algorithm=algorithm, run=run_id, ne=sc.x_star.tolist(),
                     final_estimates=finals, relative_error=final_err, time_to_tol=ttt, steps=steps, tol=tol,
                     messages=messages, mcap=str(mcap_path) if mcap_path else None, edges=edges,
                     ok=not problems, problems=problems, wall_s=wall, steps_per_s=steps / wall if wall > 0 else 0.0,
                     mode=sc.runtime.mode, detection=sc.runtime.detection, reports=reports, error=err,
                     switching=sc.law.switching)


def run(scenario: Scenario, *, out_dir: str | os.PathLike | None = None, record: bool = True,
        rerun: str = "none", tol: float = 1e-6, timeout: float = 120.0, progress: bool = False,
        compare_baseline: bool = False, run_id: str | None = None, python: str | None = None,
        attach: bool = False, zenoh_config=None, seed_port: int | None = None,
        insecure: bool = False) -> RunResult:
    """Run the scenario over Zenoh with local processes; see the module docstring."""
    run_id = run_id or new_run_id()
    root = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix="nashnet-"))
    run_dir = root / run_id
    run_dir.mkdir(parents=True, exist_ok=True)
    python = python or sys.executable
    res = _guarded(scenario, run_id=run_id, run_dir=run_dir, record=record, rerun=rerun, tol=tol,
                   timeout=timeout, progress=progress, label=f"run {scenario.name}", python=python,
                   attach=attach, zenoh_config=zenoh_config, seed_port=seed_port, insecure=insecure)
    if compare_baseline and scenario.law.kind == "resilient":
        b = scenario.with_changes(kind="baseline", on_loss="hold")
        b.name = scenario.name
        res.baseline = _guarded(b, run_id=run_id + "-baseline", run_dir=run_dir, record=record, rerun="none",
                                tol=tol, timeout=timeout, progress=progress, label=f"baseline {scenario.name}",
                                python=python, insecure=insecure)
    return res


def _guarded(sc, **kw) -> RunResult:
    """Run with SIGTERM turned into an exception, so the children are always stopped.

    A listener port is picked free, released, and bound by the child a moment later: another
    process (a second run started beside this one, say) can take it in between. A run whose child
    lost its port that way before the start is started again on fresh ports (PORT_RETRIES times); a port the
    caller chose (``seed_port``) or an attach run's endpoints are the caller's, and not retried."""
    def on_term(signum, frame):
        raise KeyboardInterrupt
    old = signal.signal(signal.SIGTERM, on_term) if threading.current_thread() is threading.main_thread() else None
    try:
        for attempt in range(PORT_RETRIES + 1):
            try:
                return asyncio.run(_run_async(sc, **kw))
            except RuntimeError as exc:
                if attempt == PORT_RETRIES or kw.get("attach") or kw.get("seed_port") or not _port_taken(exc):
                    raise
                # two runs started together pick and bind in step: a random pause parts them
                time.sleep(random.uniform(0.0, 0.5))
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


# Two N = 50 runs started together collide on a port in about one attempt of four (55 listeners
# each, picked from the ~12,800 below the ephemeral range): three more attempts.
PORT_RETRIES = 3


def _port_taken(exc: BaseException) -> bool:
    msg = str(exc)
    return "before the start" in msg and "Address already in use" in msg
