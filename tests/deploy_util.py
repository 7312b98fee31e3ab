"""Shared by the deployment tests (test_attach, test_multihost, test_compose): processes
started by hand as a container or another host would start them, the docker-compose
services as command lines, and the checks a finished ``nashnet run --attach`` must pass."""
from __future__ import annotations

import collections
import itertools
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import nashnet
from nashnet.core import scenario as scn
from nashnet.core import wire
from nashnet.recorder.mcap_log import read_log

REPO = Path(__file__).resolve().parent.parent
COMPOSE_FILE = REPO / "docker-compose.yml"
DOCKERFILE = REPO / "docker" / "Dockerfile"
NASHNET = [sys.executable, "-m", "nashnet"]


def rel(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def short_energy(tmp_path: Path, duration: float = 4.0):
    """The bundled energy scenario with a shorter horizon, written as JSON: (scenario, path)."""
    raw = json.loads(json.dumps(scn.load(scn.bundled("energy")).raw))
    raw["algorithm"]["duration"] = duration
    path = tmp_path / "energy-short.json"
    path.write_text(json.dumps(raw))
    return nashnet.load_scenario(path), path


def base_env() -> dict[str, str]:
    """The test's environment without any NASHNET_* variable (those are set per process)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("NASHNET_")}
    env["PYTHONUNBUFFERED"] = "1"
    return env


class Procs:
    """Processes started by hand, each in its own process group (start_new_session), with
    stdout/stderr in files; ``stop_all`` kills every group, whatever state it is in."""

    def __init__(self, log_dir: Path):
        self.log_dir = Path(log_dir)
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, argv: list[str], env: dict[str, str] | None = None,
              netns: str | None = None) -> subprocess.Popen:
        if netns is not None:
            argv = ["ip", "netns", "exec", netns, *argv]
        safe = name.replace("/", "-")
        with open(self.log_dir / f"{safe}.out", "wb") as out, open(self.log_dir / f"{safe}.err", "wb") as err:
            p = subprocess.Popen(argv, stdout=out, stderr=err, stdin=subprocess.DEVNULL,
                                 env=env if env is not None else base_env(), start_new_session=True)
        self.procs[name] = p
        return p

    def wait(self, names, timeout: float, poll=None) -> dict[str, int | None]:
        """Wait until every named process exited or ``timeout`` s passed; ``poll()`` is
        called every 0.1 s meanwhile. Returns the exit codes (None: still running)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if all(self.procs[n].poll() is not None for n in names):
                break
            if poll is not None:
                poll()
            time.sleep(0.1)
        return {n: self.procs[n].poll() for n in names}

    def stdout(self, name: str) -> str:
        return (self.log_dir / f"{name.replace('/', '-')}.out").read_text(errors="replace")

    def stderr(self, name: str, tail: int = 3000) -> str:
        return (self.log_dir / f"{name.replace('/', '-')}.err").read_text(errors="replace")[-tail:]

    def json(self, name: str) -> dict:
        """The one JSON object a ``--json`` process printed (its last stdout line)."""
        lines = [ln for ln in self.stdout(name).splitlines() if ln.strip()]
        assert lines, f"{name} printed nothing; stderr: {self.stderr(name)}"
        return json.loads(lines[-1])

    def logs(self) -> str:
        return "\n".join(f"--- {n} (rc {p.poll()}): {self.stderr(n, 800)}" for n, p in self.procs.items())

    def stop_all(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                _killpg(p, signal.SIGTERM)
        deadline = time.monotonic() + 3.0
        for p in self.procs.values():
            try:
                p.wait(max(0.05, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for p in self.procs.values():  # the group may outlive its leader: kill it regardless
            _killpg(p, signal.SIGKILL)
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                pass


def _killpg(p: subprocess.Popen, sig) -> None:
    try:
        os.killpg(p.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


# ------------------------------------------------------------------------ the checks

def check_attach_run(sc, out: dict[str, dict], run_id: str) -> None:
    """Everything a finished attach run must satisfy, from what each process printed with
    --json (``out``: "coordinator", "jammer", "recorder", "player/<i>") and the MCAP.

    - the coordinator's final estimates are the simulator's (1e-9 relative);
    - the jammer dropped exactly the denied (edge, step) pairs, per edge;
    - the MCAP holds every message sent, key by key: each participant's own count of what
      it published, and the counts the protocol implies (N out/<j> and in/<i>/<j> messages
      per step, one report per role), with jam notices exactly at the denied steps and
      every forwarded estimate byte-identical to what its sender published."""
    sim = nashnet.simulate(sc, compare_baseline=False)
    d = out["coordinator"]
    assert d["run"] == run_id and d["ok"], d["problems"]
    assert d["problems"] == []
    assert d["steps"] == sc.steps
    assert rel(d["final_estimates"], sim.final_estimates) < 1e-9
    assert rel([d["relative_error"]], [sim.relative_error]) < 1e-9
    assert d["time_to_tol"] == sim.time_to_tol
    for i in range(1, sc.N + 1):  # what each player said it ended with is what the coordinator reports
        assert out[f"player/{i}"]["final"] == d["final_estimates"][i - 1]
        assert out[f"player/{i}"]["sent"] == sc.steps

    # the jammer: exactly the denied (edge, step) pairs, per edge
    denied = sc.denied()  # (steps, E) in sc.edge_index() order
    edges = sc.edge_index()
    jam = out["jammer"]
    assert jam["dropped_total"] == sim.denied_pairs == int(denied.sum()) > 0
    assert d["messages"]["dropped"] == jam["dropped_total"]
    for c, (i, j) in enumerate(edges):
        assert jam["dropped"][f"{i},{j}"] == int(denied[:, c].sum()), (i, j)
        assert jam["forwarded"][f"{i},{j}"] == sc.steps - int(denied[:, c].sum()), (i, j)

    # the MCAP the recorder wrote
    rec = out["recorder"]
    assert rec["missing"] == [] and rec["stopped_by"] == "reports", rec
    assert d["mcap"] == rec["path"]
    log = read_log(rec["path"])
    assert log.closed_cleanly
    got = collections.Counter(m[0] for m in log.messages)
    assert sum(got.values()) == rec["total"]
    # the recorder's report carries its counts up to the report itself, which it records last
    assert d["messages"]["recorded"] == rec["data"]["total"] == rec["total"] - 1
    P = f"nashnet/{run_id}"
    roles = [f"player/{i}" for i in range(1, sc.N + 1)] + ["jammer", "recorder"]
    for role in roles:
        assert got[f"{P}/report/{role}"] == 1, role
    assert got[f"{P}/ctl/start"] >= 1
    reports = {}
    out_msgs: dict[tuple[int, int], bytes] = {}
    notices = collections.defaultdict(set)
    forwarded = collections.defaultdict(set)
    for topic, _log_time, _pub_time, _seq, data in log.messages:
        rec_ = wire.decode(data, run=run_id, key=topic)
        if isinstance(rec_, wire.Report):
            reports[rec_.role] = rec_.data
        elif isinstance(rec_, wire.Estimate) and "/out/" in topic:
            out_msgs[(rec_.src, rec_.k)] = bytes(data)
    for topic, _log_time, _pub_time, _seq, data in log.messages:
        if "/in/" in topic:  # one bundle per receiver and step
            rec_ = wire.decode(data, run=run_id, key=topic)
            i = rec_.dst
            for j in rec_.jam:
                notices[(i, j)].add(rec_.k)
            for e in rec_.est:  # forwarded byte for byte, inside the bundle
                assert out_msgs[(e.src, rec_.k)] in bytes(data), (topic, rec_.k)
                forwarded[(i, e.src)].add(rec_.k)
    for j in range(1, sc.N + 1):
        assert got[f"{P}/out/{j}"] == sc.steps
        assert {k for (src, k) in out_msgs if src == j} == set(range(sc.steps))
    for c, (i, j) in enumerate(edges):
        assert got[f"{P}/in/{i}"] == sc.steps  # carrier: a bundle every step
        assert notices[(i, j)] == set(np.flatnonzero(denied[:, c]).tolist()), (i, j)
        assert forwarded[(i, j)] == set(np.flatnonzero(~denied[:, c]).tolist()), (i, j)
    # each participant's own count of what it published, key by key
    sent = collections.Counter()
    for role in roles[:-1]:
        sent.update(reports[role]["published"])
    assert sent, "no participant said what it published"
    # the jammer's taps carried out/* and in/* to the recorder: they are the transport, not the record
    taps = sent.pop(f"{P}/tap/jammer", None)
    assert (taps is None) == (rec["data"]["feed"] == "direct"), "a jammer's --tap goes with a recorder's --feed tap"
    if taps is not None:
        assert taps == rec["data"]["tap"]["messages"] > 0 and rec["data"]["tap"]["gaps"] == 0
    for key, n in sent.items():
        assert got[key] == n, key
    flags = sum(n for k, n in got.items() if "/flag/" in k)
    assert flags == sum(out[f"player/{i}"]["flags_sent"] for i in range(1, sc.N + 1)) > 0


# --------------------------------------------------------------------- docker compose

SCENARIO_IN_IMAGE = "/app/scenarios/energy.toml"  # NASHNET_SCENARIO of the compose services
RUNS_IN_IMAGE = "/runs"  # the ./runs volume
ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws)/([^/:\[\]]+):(\d+)$")

# where test_multihost puts each compose service: host A holds the router, the jammer, the
# recorder and the coordinator; the players are spread over hosts B and C
PLACEMENT = {"router": "a", "jammer": "a", "recorder": "a", "coordinator": "a",
             "player1": "b", "player2": "b", "player3": "b", "player4": "c", "player5": "c"}


def load_compose(path: Path = COMPOSE_FILE) -> dict:
    """docker-compose.yml as compose reads it (YAML; the ``x-nashnet`` anchor merged into the services)."""
    yaml = pytest.importorskip("yaml", reason="needs PyYAML (the test extra: pip install -e '.[test]')")
    return yaml.safe_load(Path(path).read_text())


def start_order(compose: dict) -> list[str]:
    """Services in an order that respects depends_on (what ``docker compose up`` does)."""
    svcs = compose["services"]
    order: list[str] = []
    seen: set[str] = set()

    def visit(name, path=()):
        assert name in svcs, f"depends_on names an undefined service {name!r}"
        assert name not in path, f"depends_on cycle: {path + (name,)}"
        if name in seen:
            return
        for dep in depends_on(svcs[name]):
            visit(dep, path + (name,))
        seen.add(name)
        order.append(name)

    for name in svcs:
        visit(name)
    return order


def depends_on(svc: dict) -> list[str]:
    dep = svc.get("depends_on", [])
    return list(dep) if isinstance(dep, (list, dict)) else []


def is_nashnet(svc: dict) -> bool:
    """Built from docker/Dockerfile: its command is a ``nashnet`` command line."""
    return "build" in svc


def endpoints(argv: list[str]) -> tuple[list[str], list[str]]:
    """(-l/--listen values, -e/--connect values) of a command line."""
    listen, connect = [], []
    for flag, val in itertools.pairwise(argv):
        if flag in ("-l", "--listen"):
            listen.append(val)
        elif flag in ("-e", "--connect"):
            connect.append(val)
    return listen, connect


def netns_commands(compose: dict, address: dict[str, str], scenario: str, runs: str,
                   cwd: Path | None = None) -> dict[str, tuple]:
    """Every compose service as (argv, env) to run on the test's "hosts", changed only by:
    ``tcp/<service>:<port>`` (or ``tls/``) -> ``tcp/<address[service]>:<port>``; the scenario in
    the image (NASHNET_SCENARIO, and ``energy`` as ``nashnet run``'s argument) -> ``scenario``
    (a shorter one); ``/runs`` -> ``runs``; a secret, ``/run/secrets/<name>`` -> its file
    (relative to ``cwd``, where compose was run); the ``nashnet`` entrypoint -> this Python's
    ``-m nashnet``; ``--json`` appended (but not to ``nashnet router``, which prints no result),
    so the test can read each result."""
    secret_files = {f"/run/secrets/{name}": str(Path(cwd or ".") / s["file"])
                    for name, s in compose.get("secrets", {}).items()}

    def sub(s: str) -> str:
        m = ENDPOINT.match(s)
        if m and m.group(2) in compose["services"]:
            return f"{m.group(1)}/{address[m.group(2)]}:{m.group(3)}"
        if s in (SCENARIO_IN_IMAGE, "energy"):
            return scenario
        if s == RUNS_IN_IMAGE or s.startswith(RUNS_IN_IMAGE + "/"):
            return runs + s[len(RUNS_IN_IMAGE):]
        if s in secret_files:
            return secret_files[s]
        return s

    cmds = {}
    for name, svc in compose["services"].items():
        assert is_nashnet(svc), f"{name}: not the nashnet image ({svc.get('image')}); nothing here runs it"
        env = base_env()
        env.update({k: sub(str(v)) for k, v in svc.get("environment", {}).items()})
        args = [sub(a) for a in svc["command"]]
        cmds[name] = ([*NASHNET, *args] + ([] if args[0] == "router" else ["--json"]), env)
    return cmds
