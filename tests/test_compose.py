"""docker-compose.yml, docker/Dockerfile and ``nashnet compose`` / ``nashnet router``, checked
without Docker: the file is exactly what the generator writes; every service's command line
parses with nashnet's own argparse under the service's environment and builds a valid Zenoh
config; the players are 1..N of the scenario, each waiting for exactly the peers ``nashnet run``
would have it wait for; one run id; every endpoint dialled is one a defined service listens on;
the image holds the scenario the coordinator uses. The commands run for real across network
namespaces in test_multihost.py, and in containers in test_docker.py."""
import fnmatch
import importlib.metadata
import json
import os
import shlex
import signal
import subprocess
import time

import pytest
import zenoh

from nashnet.cli import build_parser
from nashnet.cli import compose as cc
from nashnet.core import scenario as scn
from nashnet.core.keys import player_role
from nashnet.runtime import zconf

from deploy_util import (COMPOSE_FILE, DOCKERFILE, ENDPOINT, NASHNET, PLACEMENT, REPO, RUNS_IN_IMAGE,
                         SCENARIO_IN_IMAGE, base_env, depends_on, endpoints, is_nashnet, load_compose,
                         netns_commands, start_order)

RUN_ID = "demo"
yaml = pytest.importorskip("yaml", reason="needs PyYAML (the test extra: pip install -e '.[test]')")


@pytest.fixture(scope="module")
def compose():
    return load_compose()


def nashnet_cli(*args, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([*NASHNET, *args], capture_output=True, text=True, timeout=60, cwd=cwd, env=base_env())


def generate(capsys, monkeypatch, *args, cwd=None) -> tuple[int, str, str]:
    """``nashnet compose ARGS`` in this process (a subprocess costs seconds of imports on a
    loaded machine): (exit code, stdout, stderr)."""
    from nashnet.cli import main

    with monkeypatch.context() as m:
        if cwd is not None:
            m.chdir(cwd)
        capsys.readouterr()
        rc = main(["compose", *args])
        out, err = capsys.readouterr()
    return rc, out, err


def dockerfile() -> list[tuple[str, str]]:
    """The Dockerfile's instructions as (INSTRUCTION, arguments), continuation lines joined."""
    out, cont = [], ""
    for raw in DOCKERFILE.read_text().splitlines():
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        if s.endswith("\\"):
            cont += s[:-1] + " "
            continue
        instr, _, rest = (cont + s).partition(" ")
        cont = ""
        out.append((instr.upper(), rest.strip()))
    return out


def parse(svc: dict, monkeypatch):
    """The service's nashnet command line, parsed by nashnet's parser with the service's
    environment applied (the flags' defaults read it when the parser is built)."""
    with monkeypatch.context() as m:
        for k in list(os.environ):
            if k.startswith("NASHNET_"):
                m.delenv(k)
        for k, v in svc.get("environment", {}).items():
            m.setenv(k, v)
        try:
            return build_parser().parse_args(svc["command"])
        except SystemExit:
            pytest.fail(f"does not parse: nashnet {shlex.join(svc['command'])}")


def energy():
    return scn.load(scn.bundled("energy"))


@pytest.mark.net
def test_the_file_is_what_nashnet_compose_writes():
    r = nashnet_cli("compose", "energy")
    assert r.returncode == 0, r.stderr
    assert COMPOSE_FILE.read_text() == r.stdout, "docker-compose.yml is stale: nashnet compose energy > docker-compose.yml"
    loaded = yaml.safe_load(r.stdout)
    assert loaded.pop("x-nashnet") == cc.common()
    assert loaded == cc.compose_dict(energy(), "energy")  # the YAML says what the dict says


def test_compose_file_shape(compose):
    assert set(compose) == {"services", "x-nashnet"}  # no top-level name: docker-compose 1.x rejects it
    services = compose["services"]
    assert set(services) == set(PLACEMENT)  # test_multihost places every service on a host
    images = set()
    for name, svc in services.items():
        assert isinstance(svc["command"], list) and all(isinstance(a, str) for a in svc["command"]), name
        assert all(isinstance(k, str) and isinstance(v, str) for k, v in svc.get("environment", {}).items()), name
        assert "entrypoint" not in svc, name  # the image's entrypoint (nashnet) is what runs
        assert svc["init"] is True, name  # an init as PID 1 forwards SIGTERM: `down` does not wait 10 s
        assert is_nashnet(svc), name
        assert svc["build"] == {"context": ".", "dockerfile": "docker/Dockerfile",
                                "args": {"BASE": "${NASHNET_BASE:-python:3.11-slim-bookworm}"}}, name
        images.add(svc["image"])
        for vol in svc.get("volumes", []):
            host, container = vol.split(":")[:2]
            assert host.startswith("./") and container.startswith("/"), vol
    assert images == {cc.IMAGE}  # built once (nashnet:<nashnet.__version__>), one image for every service
    order = start_order(compose)  # no cycle, no undefined name
    assert order[0] == "router" and order[-1] == "coordinator"
    assert set(depends_on(services["coordinator"])) == set(services) - {"coordinator"}
    assert services["router"]["command"][0] == "router" and "healthcheck" in services["router"]
    for name, svc in services.items():
        if name == "router":
            continue
        want = "service_healthy"  # everyone waits until the router accepts connections
        assert svc["depends_on"]["router"] == {"condition": want}, name
        if name != "coordinator":
            assert list(svc["depends_on"]) == ["router"], name
    # the health check dials the router's own endpoint
    test = services["router"]["healthcheck"]["test"]
    host, port = ENDPOINT.match(endpoints(services["router"]["command"])[0][0]).group(2, 3)
    assert test[0] == "CMD" and f"('{host}', {port})" in test[-1], test


def test_dockerfile_builds_the_image_the_services_use():
    ins = dockerfile()
    assert ins[0] == ("ARG", "BASE=python:3.11-slim-bookworm")  # users pull the official image
    froms = [a for i, a in ins if i == "FROM"]
    assert froms and all(f.split()[0] == "${BASE}" for f in froms), froms  # CI passes a local one
    assert ins[-2:] == [("ENTRYPOINT", '["nashnet"]'), ("CMD", '["--help"]')]
    runs = " ".join(a for i, a in ins if i == "RUN")
    assert "--no-index" in runs and "/wheelhouse" in runs  # OFFLINE=1: only the wheelhouse
    assert f"{os.path.dirname(SCENARIO_IN_IMAGE)}" in runs  # the bundled scenarios at /app/scenarios
    # what the COPYs read from the build context is there and the .dockerignore keeps it
    ignore = [ln.strip() for ln in (REPO / ".dockerignore").read_text().splitlines()
              if ln.strip() and not ln.startswith("#")]

    def kept(rel: str) -> bool:
        keep = True
        for pat in ignore:  # later lines win, `!` re-includes (Docker's rules)
            neg = pat.startswith("!")
            pat = pat.lstrip("!")
            if fnmatch.fnmatch(rel, pat) or fnmatch.fnmatch(rel, pat.removeprefix("**/")) or \
                    rel.startswith(pat.rstrip("/") + "/") or any(fnmatch.fnmatch(part, pat.removeprefix("**/"))
                                                                 for part in rel.split("/")):
                keep = neg
        return keep

    for i, a in ins:
        if i != "COPY" or a.startswith("--from="):
            continue
        *srcs, _dst = shlex.split(a)
        for src in srcs:
            p = REPO / src
            assert p.exists(), f"COPY {src}: not in the build context"
            files = [p] if p.is_file() else [f for f in p.rglob("*") if f.is_file() and "__pycache__" not in f.parts
                                             and not f.name.endswith(".whl")]
            for f in files:
                rel = f.relative_to(REPO).as_posix()
                assert kept(rel), f"{rel} is copied but the .dockerignore drops it"
    for junk in (".venv/bin/python", "runs/demo.mcap", ".git/HEAD", "tests/test_compose.py"):
        assert not kept(junk), f"{junk} would be sent to the builder"
    # the participants' scenario is the bundled one the coordinator's `energy` names, byte for byte
    assert scn.bundled("energy").parent.name == "scenarios" and SCENARIO_IN_IMAGE.endswith("/energy.toml")
    assert (REPO / "nashnet" / "scenarios" / "energy.toml").read_bytes() == scn.bundled("energy").read_bytes()


def test_every_service_command_parses_and_they_fit_together(compose, monkeypatch):
    sc = energy()
    services = compose["services"]
    parsed = {name: parse(svc, monkeypatch) for name, svc in services.items()}
    commands = {name: a.command for name, a in parsed.items()}
    assert sorted(commands.values()) == sorted(["router", "run", "jammer", "recorder"] + ["player"] * sc.N), commands

    listens = {name: endpoints(svc["command"])[0] for name, svc in services.items()}
    for name, svc in services.items():
        args = parsed[name]
        zconf.config_from_args(args)  # zenoh itself accepts the mode and every endpoint
        assert args.mode is None, name  # peers (zenoh's default); `nashnet router` is a router
        assert args.no_multicast_scouting, f"{name}: multicast scouting must be off (containers)"
        assert listens[name], f"{name} listens nowhere the others could dial"
        for ep in listens[name]:  # the coordinator may run as `compose run`'s one-off container
            m = ENDPOINT.match(ep)
            want = "0.0.0.0" if name == "coordinator" else name
            assert m and m.group(2) == want, f"{name} listens on {ep}: expected {want}"
        connect = endpoints(svc["command"])[1]
        if name != "router":  # every nashnet process dials the router (gossip does the rest)
            assert connect == listens["router"], f"{name} dials {connect}"
        for ep in connect:  # and whatever is dialled is an endpoint a defined service listens on
            m = ENDPOINT.match(ep)
            assert m and m.group(2) in services and ep in listens[m.group(2)], f"{name} dials {ep}"
    # test_multihost puts several services on one host: their ports must differ there
    placed = [(PLACEMENT[n], ENDPOINT.match(ep).group(3)) for n, eps in listens.items() for ep in eps]
    assert len(placed) == len(set(placed)), placed

    # one run, one scenario
    parsed.pop("router")
    run_ids = {name: (a.run_id if a.command == "run" else a.run) for name, a in parsed.items()}
    assert set(run_ids.values()) == {RUN_ID}, run_ids
    coord = parsed["coordinator"]
    assert coord.command == "run" and coord.attach and coord.scenario == "energy"
    for name, a in parsed.items():
        if name != "coordinator":
            assert a.scenario == SCENARIO_IN_IMAGE, name

    # the players are 1..N, each waiting for whom `nashnet run` has its own players wait for
    players = {a.id: name for name, a in parsed.items() if a.command == "player"}
    assert sorted(players) == list(range(1, sc.N + 1)), players
    for i, name in players.items():
        nb = set(sc.graph.in_neighbours(i - 1).tolist()) | set(sc.graph.out_neighbours(i - 1).tolist())
        want = {"jammer", "recorder"} | {player_role(j + 1) for j in nb}
        assert set(parsed[name].peers.split(",")) == want, name
        assert not parsed[name].no_jammer
    everyone = {player_role(i) for i in range(1, sc.N + 1)}
    jam = next(a for a in parsed.values() if a.command == "jammer")
    assert set(jam.peers.split(",")) == everyone | {"recorder"}
    rec_name, rec = next((n, a) for n, a in parsed.items() if a.command == "recorder")
    expected = set(rec.expect) | {player_role(i) for i in range(1, (rec.players or 0) + 1)}
    assert expected == everyone | {"jammer"}
    assert rec.rerun == ["none"]
    # what the recorder and the coordinator write lands in the ./runs volume
    for name, path in ((rec_name, rec.out), ("coordinator", coord.out)):
        assert path == RUNS_IN_IMAGE or path.startswith(RUNS_IN_IMAGE + "/"), (name, path)
        assert f"./runs:{RUNS_IN_IMAGE}" in services[name].get("volumes", []), name


def test_multihost_runs_these_commands_with_only_the_documented_changes(compose):
    """What test_multihost runs is each service's command, changed only where netns_commands
    says: endpoint hosts, the scenario, /runs, the interpreter, and --json at the end."""
    address = {svc: f"10.0.0.{k}" for k, svc in enumerate(compose["services"], 1)}
    cmds = netns_commands(compose, address, "/tmp/short.json", "/tmp/runs")
    for name, svc in compose["services"].items():
        argv, env = cmds[name]
        assert argv[:len(NASHNET)] == NASHNET, name
        json_flag = name != "router"
        assert (argv[-1] == "--json") == json_flag, name
        args = argv[len(NASHNET):len(argv) - json_flag]
        assert len(args) == len(svc["command"]), name
        for new, old in zip(args, svc["command"]):
            m = ENDPOINT.match(old)
            if m and m.group(2) in compose["services"]:
                assert new == old.replace(f"/{m.group(2)}:", f"/{address[m.group(2)]}:"), (name, old)
            elif old in (SCENARIO_IN_IMAGE, "energy"):
                assert new == "/tmp/short.json"
            elif old.startswith(RUNS_IN_IMAGE):
                assert new == "/tmp/runs" + old[len(RUNS_IN_IMAGE):]
            else:
                assert new == old, (name, old)
        for k, v in svc.get("environment", {}).items():
            assert env[k] == ("/tmp/short.json" if v == SCENARIO_IN_IMAGE else v), (name, k)


# ------------------------------------------------------------------ the generator

def test_generator_follows_the_scenario_graph_and_mounts_a_scenario_file(tmp_path, capsys, monkeypatch):
    """Another N and graph (Cournot, 6 players), from a file: the file is mounted read-only in
    every container that reads it, each player waits for its own neighbours, and the ports of
    the multi-host placement never clash."""
    src = scn.bundled("cournot")
    (tmp_path / "my game.toml").write_bytes(src.read_bytes())
    rc, out, err = generate(capsys, monkeypatch, "my game.toml", "--run", "c6", cwd=tmp_path)
    assert rc == 0, err
    d = yaml.safe_load(out)
    sc = scn.load(src)
    svcs = d["services"]
    assert set(svcs) == {"router", "jammer", "recorder", "coordinator"} | {f"player{i}" for i in range(1, sc.N + 1)}
    mount = "./my game.toml:/app/scenario/my game.toml:ro"
    for name, svc in svcs.items():
        if name != "router":
            assert mount in svc["volumes"], name
            assert svc.get("environment", {}).get("NASHNET_SCENARIO", "/app/scenario/my game.toml") \
                == "/app/scenario/my game.toml", name
    assert svcs["coordinator"]["command"][:2] == ["run", "/app/scenario/my game.toml"]
    for i in range(1, sc.N + 1):
        nb = set(sc.graph.in_neighbours(i - 1).tolist()) | set(sc.graph.out_neighbours(i - 1).tolist())
        env = svcs[f"player{i}"]["environment"]
        assert env["NASHNET_ID"] == str(i) and env["NASHNET_RUN"] == "c6"
        assert set(env["NASHNET_PEERS"].split(",")) == {"jammer", "recorder"} | {player_role(j + 1) for j in nb}
    ports = [ENDPOINT.match(endpoints(s["command"])[0][0]).group(3) for s in svcs.values()]
    assert len(set(ports)) == len(ports)
    assert "/runs/c6.mcap" in svcs["recorder"]["command"]


def test_generator_without_a_jammer_and_with_zenohd(tmp_path, capsys, monkeypatch):
    raw = json.loads(json.dumps(energy().raw))
    raw.setdefault("runtime", {})["jammer"] = False
    raw["attack"] = {"kind": "none"}  # with no jammer, nobody could carry out an attack
    (tmp_path / "nojam.json").write_text(json.dumps(raw))
    rc, out, err = generate(capsys, monkeypatch, "nojam.json", "--router", "zenohd", cwd=tmp_path)
    assert rc == 0, err
    svcs = yaml.safe_load(out)["services"]
    assert "jammer" not in svcs
    assert "--expect" not in svcs["recorder"]["command"]
    assert all("jammer" not in s.get("environment", {}).get("NASHNET_PEERS", "") for s in svcs.values())
    router = svcs["router"]
    # the zenohd of the zenoh installed here (the image installs the same wheels)
    assert router["image"] == f"eclipse/zenoh:{importlib.metadata.version('eclipse-zenoh')}" and "build" not in router
    assert router["command"] == ["-l", "tcp/router:7447", "--no-multicast-scouting"]  # zenohd's flags
    assert svcs["player1"]["depends_on"]["router"] == {"condition": "service_started"}  # no health check there


@pytest.mark.parametrize("args, field", [(["nosuch"], "scenario"), (["energy", "--run", "a/b"], "--run"),
                                         (["energy", "--router", "zenohd", "--credentials", "s"], "--router")])
def test_generator_bad_input_is_one_line_and_exit_2(args, field, capsys, monkeypatch):
    rc, out, err = generate(capsys, monkeypatch, *args)
    assert rc == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and "Traceback" not in err, err


# ------------------------------------------------------------------------ the router

@pytest.mark.net
def test_router_routes_between_clients_and_stops_on_sigterm():
    """`nashnet router`: two client sessions (which talk only through a router) exchange a put
    through it; SIGTERM closes it at once with exit 0."""
    port = zconf.free_ports(1)[0]
    ep = zconf.loopback_endpoint(port)
    p = subprocess.Popen([*NASHNET, "router", "-l", ep, "--no-multicast-scouting"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=base_env(), start_new_session=True)
    try:
        zconf.wait_port(port, timeout=30)

        def client():
            c = zenoh.Config()
            c.insert_json5("mode", '"client"')
            c.insert_json5("connect/endpoints", json.dumps([ep]))
            c.insert_json5("scouting/multicast/enabled", "false")
            return zenoh.open(c)

        a, b = client(), client()
        try:
            sub = b.declare_subscriber("nashnet/test/router", zenoh.handlers.FifoChannel(16))
            got = None
            for _ in range(100):  # until the subscription has reached the router
                a.put("nashnet/test/router", b"hello")
                got = sub.try_recv()
                if got is not None:
                    break
                time.sleep(0.1)
            assert got is not None and got.payload.to_bytes() == b"hello"
        finally:
            a.close()
            b.close()
        os.killpg(p.pid, signal.SIGTERM)
        out, err = p.communicate(timeout=20)
        assert p.returncode == 0, err
        assert f"listening on {ep}" in out and "SIGTERM, closed" in out, out
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(10)


def test_router_refuses_another_mode(capsys):
    from nashnet.cli import main

    assert main(["router", "-m", "peer"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--mode" in err, err


def _compose_cli() -> list[str] | None:
    import shutil

    if shutil.which("docker") and subprocess.run(["docker", "compose", "version"], capture_output=True,
                                                 timeout=30).returncode == 0:
        return ["docker", "compose"]
    return ["docker-compose"] if shutil.which("docker-compose") else None


@pytest.mark.net
def test_compose_itself_accepts_the_files(tmp_path, capsys, monkeypatch):
    """Compose's own schema check (`config -q`, no engine needed) on the repository's file and on
    a generated one with a mounted scenario; docker-compose 1.x rejects what v2 would let pass
    (a top-level name), so this runs whichever is installed."""
    cli = _compose_cli()
    if cli is None:
        pytest.skip("no docker compose or docker-compose installed (test_docker installs docker-compose under CI=true)")
    (tmp_path / "cournot.toml").write_bytes(scn.bundled("cournot").read_bytes())
    rc, out, err = generate(capsys, monkeypatch, "cournot.toml", "--router", "zenohd", cwd=tmp_path)
    assert rc == 0, err
    (tmp_path / "docker-compose.yml").write_text(out)
    for f in (COMPOSE_FILE, tmp_path / "docker-compose.yml"):
        r = subprocess.run([*cli, "-f", str(f), "config", "-q"], capture_output=True, text=True, timeout=60,
                           cwd=f.parent)
        assert r.returncode == 0, f"{f}: {r.stderr}"


@pytest.mark.net
def test_generator_with_credentials_gives_each_service_only_its_own(tmp_path, capsys, monkeypatch):
    """--credentials DIR: the run's files made once (0600; the router's too), one secret per
    service, its own only; every endpoint tls/; the router holds the router certificate (and so
    the run's ACL) and every participant is a client of it, listening nowhere (behind a router
    the participants' ACL sees only the router, docs/security.md); every command still parses;
    a second call reuses the files, and a directory made for another N is refused in one line."""
    rc, out, err = generate(capsys, monkeypatch, "energy", "--credentials", "secrets", cwd=tmp_path)
    assert rc == 0, err
    assert out.startswith("# Generated by `nashnet compose energy --credentials secrets`")
    assert all(ln.startswith("# ") for ln in out.split("\n\n")[0].splitlines())  # the header is all comment
    d = yaml.safe_load(out)
    files = tmp_path / "secrets" / "credentials"
    sc = energy()
    users = [f"player-{i}" for i in range(1, sc.N + 1)] + ["jammer", "recorder", "launcher", "router"]
    assert sorted(p.name for p in files.iterdir()) == sorted(f"{u}.json" for u in users)
    assert all(p.stat().st_mode & 0o077 == 0 for p in files.iterdir())
    assert d["secrets"] == {u: {"file": f"./secrets/credentials/{u}.json"} for u in users}
    svcs = d["services"]
    role_of = {"coordinator": "launcher", "jammer": "jammer", "recorder": "recorder", "router": "router",
               **{f"player{i}": f"player-{i}" for i in range(1, sc.N + 1)}}
    assert set(svcs) == set(role_of)
    for name, svc in svcs.items():
        assert svc["secrets"] == [role_of[name]], name
        assert svc["environment"]["NASHNET_CREDENTIALS"] == f"/run/secrets/{role_of[name]}", name
        listen, connect = endpoints(svc["command"])
        if name == "router":
            assert listen == ["tls/router:7447"] and connect == [] and "healthcheck" in svc
            assert "depends_on" not in svc
        else:
            assert listen == [] and connect == ["tls/router:7447"], name
            assert svc["command"][svc["command"].index("-m") + 1] == "client", name
            assert svc["depends_on"]["router"] == {"condition": "service_healthy"}, name
        with monkeypatch.context() as m:
            for k, v in svc["environment"].items():
                m.setenv(k, v)
            build_parser().parse_args(svc["command"])
    before = {p.name: p.read_bytes() for p in files.iterdir()}
    rc, out2, err = generate(capsys, monkeypatch, "energy", "--credentials", "secrets", cwd=tmp_path)
    assert rc == 0 and out2 == out and before == {p.name: p.read_bytes() for p in files.iterdir()}
    rc, out3, err = generate(capsys, monkeypatch, "cournot", "--credentials", "secrets", cwd=tmp_path)
    assert rc == 2 and out3 == "" and len(err.strip().splitlines()) == 1 and "--credentials" in err, err
