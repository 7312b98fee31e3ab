"""docker-compose.yml and docker/Dockerfile, checked without Docker (there is no engine
here): every service's command line parses with nashnet's own argparse under the service's
environment and builds a valid Zenoh config; the players are 1..N of the scenario, each
waiting for exactly the peers ``nashnet run`` would have it wait for; one run id; every
endpoint dialled is one a defined service listens on; the image holds the scenario the
coordinator uses and the Zenoh version the router runs. The commands themselves run for
real, across network namespaces, in test_multihost.py."""
import argparse
import fnmatch
import importlib.metadata
import os
import shlex

import pytest

from nashnet.cli import build_parser
from nashnet.core import scenario as scn
from nashnet.core.keys import player_role
from nashnet.runtime import zconf

from deploy_util import (DOCKERFILE, ENDPOINT, NASHNET, PLACEMENT, REPO, RUNS_IN_IMAGE, SCENARIO_IN_IMAGE,
                         depends_on, endpoints, is_nashnet, load_compose, netns_commands, start_order)

RUN_ID = "demo"


@pytest.fixture(scope="module")
def compose():
    return load_compose()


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


def router_args(svc: dict):
    """zenohd's flags -l/-e/-c/--cfg/--no-multicast-scouting are zenoh-python's (add_zenoh_args)."""
    p = zconf.add_zenoh_args(argparse.ArgumentParser(prog="zenohd", allow_abbrev=False))  # clap: no abbreviations
    try:
        args = p.parse_args(svc["command"])
    except SystemExit:
        pytest.fail(f"router flags outside what test_multihost's stand-in understands: {svc['command']}")
    args.mode = args.mode or "router"
    return args


def energy():
    return scn.load(scn.bundled("energy"))


def test_compose_file_shape(compose):
    assert set(compose) <= {"name", "services", "volumes", "networks"} | {k for k in compose if k.startswith("x-")}
    services = compose["services"]
    assert set(services) == set(PLACEMENT)  # test_multihost places every service on a host
    images = set()
    for name, svc in services.items():
        assert isinstance(svc["command"], list) and all(isinstance(a, str) for a in svc["command"]), name
        assert all(isinstance(k, str) and isinstance(v, str) for k, v in svc.get("environment", {}).items()), name
        assert "entrypoint" not in svc, name  # the image's entrypoint (nashnet / zenohd) is what runs
        if is_nashnet(svc):
            assert svc["build"] == {"context": ".", "dockerfile": "docker/Dockerfile"}, name
            images.add(svc["image"])
        else:
            assert name == "router" and svc["image"].startswith("eclipse/zenoh:")
        for vol in svc.get("volumes", []):
            host, container = vol.split(":")[:2]
            assert host.startswith("./") and container.startswith("/"), vol
    assert len(images) == 1  # built once, one image for every nashnet service
    order = start_order(compose)  # no cycle, no undefined name
    assert order[0] == "router" and order[-1] == "coordinator"
    assert set(depends_on(services["coordinator"])) == set(services) - {"coordinator"}
    for name, svc in services.items():
        if name not in ("router", "coordinator"):
            assert depends_on(svc) == ["router"], name


def test_dockerfile_builds_the_image_the_services_use(compose):
    ins = dockerfile()
    assert ins[0] == ("FROM", "python:3.11-slim")
    assert ("ENTRYPOINT", '["nashnet"]') in ins
    runs = [a for i, a in ins if i == "RUN"]
    assert any(shlex.split(r)[:3] == ["pip", "install", "."] for r in runs), runs
    workdir = [a for i, a in ins if i == "WORKDIR"][-1]
    ignore = [ln.strip() for ln in (DOCKERFILE.parent / "Dockerfile.dockerignore").read_text().splitlines()
              if ln.strip() and not ln.startswith("#")]
    in_image = {}  # path in the image -> file in the repository
    for i, a in ins:
        if i != "COPY":
            continue
        *srcs, dst = shlex.split(a)
        dst = os.path.normpath(os.path.join(workdir, dst))
        for src in srcs:
            p = REPO / src
            assert p.exists(), f"COPY {src}: not in the build context"
            if p.is_file():
                files = {(os.path.join(dst, p.name) if len(srcs) > 1 or a.rstrip().endswith("/") else dst): p}
            else:
                files = {os.path.join(dst, f.relative_to(p).as_posix()): f for f in p.rglob("*")
                         if f.is_file() and "__pycache__" not in f.parts}
            for f in files.values():
                rel = f.relative_to(REPO).as_posix()
                hit = [pat for pat in ignore if fnmatch.fnmatch(rel, pat) or fnmatch.fnmatch(rel, pat.removeprefix("**/"))]
                assert not hit, f"{rel} is copied but the .dockerignore drops it ({hit})"
            in_image.update(files)
    # the participants' scenario is in the image, and it is the coordinator's `energy`, byte for byte
    assert SCENARIO_IN_IMAGE in in_image, sorted(in_image)
    assert in_image[SCENARIO_IN_IMAGE].read_bytes() == scn.bundled("energy").read_bytes()
    # one Zenoh version: the router image's tag, the image's pin, and the one tested here
    arg = dict(a.split("=", 1) for i, a in ins if i == "ARG" and "=" in a)
    assert any("eclipse-zenoh==${ZENOH_VERSION}" in r for r in runs)
    tag = compose["services"]["router"]["image"].split(":", 1)[1]
    assert tag == arg["ZENOH_VERSION"] == importlib.metadata.version("eclipse-zenoh")


def test_every_service_command_parses_and_they_fit_together(compose, monkeypatch):
    sc = energy()
    services = compose["services"]
    parsed = {name: parse(svc, monkeypatch) for name, svc in services.items() if is_nashnet(svc)}
    commands = {name: a.command for name, a in parsed.items()}
    assert sorted(commands.values()) == sorted(["run", "jammer", "recorder"] + ["player"] * sc.N), commands

    listens = {name: endpoints(svc["command"])[0] for name, svc in services.items()}
    for name, svc in services.items():
        args = parsed.get(name) or router_args(svc)
        zconf.config_from_args(args)  # zenoh itself accepts the mode and every endpoint
        assert args.mode in (None, "peer") or name == "router", name
        assert args.no_multicast_scouting, f"{name}: multicast scouting must be off (containers)"
        assert listens[name], f"{name} listens nowhere the others could dial"
        for ep in listens[name]:
            m = ENDPOINT.match(ep)
            assert m and m.group(2) == name, f"{name} listens on {ep}: expected its own name"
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
        args = argv[len(NASHNET):-1] if is_nashnet(svc) else argv[3:]
        if is_nashnet(svc):
            assert argv[:len(NASHNET)] == NASHNET and argv[-1] == "--json", name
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
