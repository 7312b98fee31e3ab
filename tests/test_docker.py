"""docker-compose.yml in real containers: a Docker engine (installed with apt and started here
when there is none), the base image, the nashnet image built from docker/Dockerfile, then the
compose services of the bundled energy scenario on the compose bridge network.

- The run: every service's command as in docker-compose.yml, with ``--json`` appended (except
  the router's) so the test reads each result from ``docker logs``; the coordinator equals the
  simulator to 1e-9, the jammer dropped exactly the schedule's denied pairs, the MCAP in the
  bind-mounted ./runs holds every message (tests/deploy_util.py, ``check_attach_run``) and
  passes ``nashnet replay --check``.
- The crash: docker-compose.yml as it is; once player 3 is seen stepping in the MCAP, ``docker
  kill`` its container; the coordinator must fail within seconds and name player/3.

Caching, so reruns are quick: the engine is installed only when missing (and only under CI=true
or NASHNET_DOCKER_INSTALL=1: a test run does not install system packages on a workstation), the
base image is imported only when missing, the wheelhouse keeps its wheels, and the build reuses
Docker's layer cache. One Docker test at a time per machine (a file lock). Every project is
taken down (``down -v``) and an engine started here is stopped by its pid, whatever happens.
Needs root; skips with the reason otherwise. The timings go to the terminal at the end."""
from __future__ import annotations

import fcntl
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import nashnet
from nashnet.core import scenario as scn
from nashnet.recorder.mcap_log import read_log

from deploy_util import NASHNET, REPO, RUNS_IN_IMAGE, base_env, check_attach_run, load_compose

yaml = pytest.importorskip("yaml", reason="needs PyYAML (the test extra: pip install -e '.[test]')")

BASE_IMAGE = "local/python:3.11"  # docker/base-image.sh's: Debian bookworm's python3, nothing pulled
IMAGE = f"nashnet:{nashnet.__version__}"  # what docker-compose.yml names (nashnet compose)
LOCK = Path("/tmp/nashnet-docker-test.lock")
TIMINGS: dict[str, float] = {}


pytestmark = [pytest.mark.docker, pytest.mark.slow]


def sh(argv, timeout, check=True, **kw) -> subprocess.CompletedProcess:
    r = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, **kw)
    if check and r.returncode != 0:
        raise AssertionError(f"{' '.join(map(str, argv))} -> {r.returncode}\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}")
    return r


def timed(name: str):
    class T:
        def __enter__(self):
            self.t = time.monotonic()

        def __exit__(self, *exc):
            TIMINGS[name] = TIMINGS.get(name, 0.0) + time.monotonic() - self.t
    return T()


def _last_line(s: str) -> str:
    lines = [ln for ln in s.strip().splitlines() if ln.strip()]
    return lines[-1] if lines else "(no output)"


def _engine_up() -> bool:
    return shutil.which("docker") is not None and \
        subprocess.run(["docker", "info"], capture_output=True, timeout=30).returncode == 0


def _install() -> None:
    """docker.io (engine 20.10 and CLI), docker-compose 1.29 and mmdebstrap from Debian, if missing."""
    want = {"dockerd": "docker.io", "docker": "docker.io", "docker-compose": "docker-compose",
            "mmdebstrap": "mmdebstrap"}
    missing = sorted({pkg for tool, pkg in want.items() if shutil.which(tool) is None})
    if not missing:
        return
    if os.environ.get("CI") != "true" and os.environ.get("NASHNET_DOCKER_INSTALL") != "1":
        pytest.skip(f"no {', '.join(missing)} here; CI=true or NASHNET_DOCKER_INSTALL=1 lets this test "
                    f"apt-get install them")
    if shutil.which("apt-get") is None:
        pytest.skip(f"no {', '.join(missing)} and no apt-get to install them")
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    with timed("engine install"):
        r = sh(["apt-get", "update", "-q"], 600, check=False, env=env)
        if r.returncode == 0:
            r = sh(["apt-get", "install", "-y", "-q", *missing], 900, check=False, env=env)
    if r.returncode != 0:
        pytest.skip(f"apt-get could not install {' '.join(missing)}: {_last_line(r.stderr or r.stdout)}")


def _compose_cmd() -> list[str]:
    """compose v2 (the docker CLI plugin) where there is one, else docker-compose 1.x."""
    if subprocess.run(["docker", "compose", "version"], capture_output=True, timeout=30).returncode == 0:
        return ["docker", "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    pytest.skip("no docker compose (v2 plugin) and no docker-compose")


class Docker:
    def __init__(self, compose: list[str], tmp: Path):
        self.compose, self.tmp = compose, tmp

    def project(self, name: str, services: dict, secrets: dict | None = None) -> "Project":
        d = self.tmp / name
        (d / "runs").mkdir(parents=True, exist_ok=True)
        doc = {"services": services, **({"secrets": secrets} if secrets else {})}
        (d / "docker-compose.yml").write_text(yaml.safe_dump(doc, sort_keys=False))
        return Project(self, f"nashnet-test-{os.getpid()}-{name}", d)


class Project:
    def __init__(self, docker: Docker, name: str, directory: Path):
        self.base = [*docker.compose, "-p", name, "-f", str(directory / "docker-compose.yml")]
        self.dir, self.runs = directory, directory / "runs"

    def __call__(self, *args, timeout=120, check=True):
        return sh([*self.base, *args], timeout, check=check, cwd=self.dir)

    def cid(self, service: str) -> str:
        cid = self("ps", "-q", service).stdout.strip()
        assert cid, f"no container for {service}"
        return cid

    def logs(self, service: str) -> tuple[str, str]:
        r = sh(["docker", "logs", self.cid(service)], 60)
        return r.stdout, r.stderr

    def wait(self, service: str, timeout: float) -> int:
        r = sh(["docker", "wait", self.cid(service)], timeout)
        return int(r.stdout.strip())

    def down(self):
        with timed("down"):
            self("down", "-v", "--remove-orphans", "-t", "5", timeout=180, check=False)


@pytest.fixture(scope="module")
def docker(tmp_path_factory, request):
    if os.geteuid() != 0:
        pytest.skip("needs root (to install and run a Docker engine)")
    lock = open(LOCK, "w")
    fcntl.flock(lock, fcntl.LOCK_EX)  # another test session on this machine may be using the engine
    engine = None
    tmp = tmp_path_factory.mktemp("docker")
    try:
        _install()
        if not _engine_up():
            with timed("engine start"):
                log = open(tmp / "dockerd.log", "wb")
                engine = subprocess.Popen(["dockerd", "--storage-driver=overlay2"], stdout=log, stderr=log,
                                          stdin=subprocess.DEVNULL, start_new_session=True)
                deadline = time.monotonic() + 60
                while not _engine_up():
                    if engine.poll() is not None or time.monotonic() > deadline:
                        pytest.skip(f"dockerd did not start: {_last_line((tmp / 'dockerd.log').read_text(errors='replace'))}")
                    time.sleep(0.3)
        compose = _compose_cmd()
        # both mostly download: side by side
        with timed("base image and wheelhouse"):
            wheels = subprocess.Popen([str(REPO / "docker" / "wheelhouse.sh")], stdout=subprocess.PIPE,
                                      stderr=subprocess.STDOUT, text=True, env={**os.environ, "PYTHON": sys.executable})
            try:
                r = sh([str(REPO / "docker" / "base-image.sh"), BASE_IMAGE], 900, check=False)
                if r.returncode != 0:
                    pytest.skip(f"could not make the base image {BASE_IMAGE}: {_last_line(r.stderr or r.stdout)}")
                w_out, _ = wheels.communicate(timeout=900)
            finally:
                if wheels.poll() is None:
                    wheels.kill()
                    wheels.wait(30)
            assert wheels.returncode == 0, f"docker/wheelhouse.sh failed:\n{w_out[-3000:]}"
        with timed("build"):
            sh(["docker", "build", "-q", "--build-arg", f"BASE={BASE_IMAGE}", "--build-arg", "OFFLINE=1",
                "-f", "docker/Dockerfile", "-t", IMAGE, "."], 900, cwd=REPO)
        yield Docker(compose, tmp)
    finally:
        if engine is not None:
            with timed("engine stop"):
                os.killpg(engine.pid, signal.SIGTERM)
                try:
                    engine.wait(60)
                except subprocess.TimeoutExpired:
                    os.killpg(engine.pid, signal.SIGKILL)
                    engine.wait(30)
        fcntl.flock(lock, fcntl.LOCK_UN)
        lock.close()
        capman = request.config.pluginmanager.getplugin("capturemanager")
        if TIMINGS and capman is not None:
            with capman.global_and_fixture_disabled():  # to the terminal, past pytest's capture
                print("\ntest_docker timings: " + ", ".join(f"{k} {v:.1f} s" for k, v in TIMINGS.items()))


def services() -> dict:
    return load_compose()["services"]  # the x-nashnet anchor is merged into each service


def host_path(p: str, runs: Path) -> str:
    assert p == RUNS_IN_IMAGE or p.startswith(RUNS_IN_IMAGE + "/"), p
    return str(runs) + p[len(RUNS_IN_IMAGE):]


def test_compose_run_equals_the_simulator(docker):
    svcs = services()
    for name, svc in svcs.items():
        if name != "router":
            svc["command"] = [*svc["command"], "--json"]
    proj = docker.project("run", svcs)
    try:
        with timed("up, the run"):  # in front, as docs/containers.md says: up returns the run's exit code
            up = proj("up", "--no-build", "--no-color", "--exit-code-from", "coordinator", timeout=400, check=False)
        assert up.returncode == 0, (up.stdout[-3000:], up.stderr[-3000:])
        code = proj.wait("coordinator", timeout=60)
        out = {}
        for name in svcs:
            if name == "router":
                continue
            stdout, stderr = proj.logs(name)
            lines = [ln for ln in stdout.splitlines() if ln.strip()]
            assert lines, f"{name} printed nothing; stderr: {stderr[-2000:]}"
            out["player/" + name[6:] if name.startswith("player") else name] = json.loads(lines[-1])
        assert code == 0, proj.logs("coordinator")
        for role in list(out):  # every participant exited 0 too
            assert proj.wait(role.replace("player/", "player"), timeout=60) == 0, role
        # the paths the containers printed are in the bind-mounted ./runs
        out["coordinator"]["mcap"] = host_path(out["coordinator"]["mcap"], proj.runs)
        out["recorder"]["path"] = host_path(out["recorder"]["path"], proj.runs)
        assert out["coordinator"]["mcap"] == str(proj.runs / "demo.mcap")
        sc = nashnet.load_scenario(scn.bundled("energy"))
        check_attach_run(sc, out, run_id="demo")  # simulator to 1e-9, the jammer's drops, the MCAP
        r = sh([*NASHNET, "replay", "--check", str(proj.runs / "demo.mcap")], 120, env=base_env())
        assert "closed cleanly" in r.stdout and "NOT closed" not in r.stdout, r.stdout
    finally:
        proj.down()


def test_killed_player_container_fails_the_run_fast_and_is_named(docker, tmp_path, capsys, monkeypatch):
    """On the authenticated variant (``nashnet compose energy --credentials DIR``: mutual TLS,
    the run's ACL, every participant a client of the router that holds the run's router
    certificate), so that one run covers both: it starts and steps like the plain one, and a
    killed player still fails it fast."""
    from nashnet.cli import main

    d = docker.tmp / "kill"
    d.mkdir()
    monkeypatch.chdir(d)
    capsys.readouterr()
    assert main(["compose", "energy", "--credentials", "secrets"]) == 0
    secure = yaml.safe_load(capsys.readouterr().out)
    assert "router" in secure["services"] and len(secure["secrets"]) == 5 + 4
    # every link is TLS (a tls/ listener takes nothing else), each process with its own identity
    for name, svc in secure["services"].items():
        assert all(ep.startswith("tls/") for ep in svc["command"] if "/" in ep and ":" in ep), name
        assert svc["environment"]["NASHNET_CREDENTIALS"] == f"/run/secrets/{svc['secrets'][0]}", name
    proj = docker.project("kill", secure["services"], secrets=secure["secrets"])
    mcap = proj.runs / "demo.msgpack.mcap"  # the recorder's spool while the run is on (docs/recording.md)
    try:
        proj("up", "-d", "--no-build", timeout=300)
        coord = proj.cid("coordinator")
        deadline = time.monotonic() + 120
        while True:  # until player 3's estimates are in the spool (the recorder flushes twice a second)
            assert time.monotonic() < deadline, proj.logs("coordinator")
            assert sh(["docker", "inspect", "-f", "{{.State.Running}}", coord], 30).stdout.strip() == "true", \
                proj.logs("coordinator")
            if mcap.exists() and any(t == "nashnet/demo/out/3" for t, *_ in read_log(mcap).messages):
                break
            time.sleep(0.5)
        sh(["docker", "kill", proj.cid("player3")], 60)
        t0 = time.monotonic()
        code = proj.wait("coordinator", timeout=120)
        TIMINGS["kill to coordinator exit"] = elapsed = time.monotonic() - t0
        stdout, stderr = proj.logs("coordinator")
        assert code != 0, (stdout, stderr)
        assert "player/3" in stdout + stderr, (stdout, stderr)
        assert elapsed < 20, f"the coordinator took {elapsed:.1f} s to fail"  # ~2-3 s; lenient for a loaded machine
        # and nobody is left waiting: every other participant stops once the coordinator has gone
        # (the router is not a participant: it stays up until `down`, as in the plain file)
        for svc in secure["services"]:
            if svc in ("coordinator", "player3", "router"):
                continue
            assert proj.wait(svc, timeout=30) != 0, svc
            out, err = proj.logs(svc)
            assert "coordinator (launcher) went away" in out + err, (svc, out, err)
        TIMINGS["kill to every container exited"] = time.monotonic() - t0
    finally:
        proj.down()


def test_up_in_front_returns_non_zero_when_a_player_container_is_killed(docker):
    """`docker-compose up --exit-code-from coordinator`, as docs/containers.md says to run it:
    a killed player makes `up` return, non-zero, within seconds (not after any timeout)."""
    proj = docker.project("upkill", services())
    mcap = proj.runs / "demo.msgpack.mcap"  # the recorder's spool while the run is on (docs/recording.md)
    up = subprocess.Popen([*proj.base, "up", "--no-build", "--no-color", "--exit-code-from", "coordinator"],
                          cwd=proj.dir, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 120
        while True:  # until player 3's estimates are in the spool
            assert time.monotonic() < deadline and up.poll() is None, "the run never stepped"
            if mcap.exists() and any(t == "nashnet/demo/out/3" for t, *_ in read_log(mcap).messages):
                break
            time.sleep(0.5)
        sh(["docker", "kill", proj.cid("player3")], 60)
        t0 = time.monotonic()
        out, _ = up.communicate(timeout=120)
        TIMINGS["kill to up returned"] = elapsed = time.monotonic() - t0
        assert up.returncode != 0, out[-3000:]
        assert elapsed < 30, f"up took {elapsed:.1f} s to return"
    finally:
        if up.poll() is None:
            up.kill()
            up.communicate()
        proj.down()
