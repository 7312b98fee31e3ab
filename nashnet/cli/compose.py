"""``nashnet compose SCENARIO``: the docker-compose file of a run, one service per process
(router, jammer, recorder, players 1..N, coordinator), derived from the scenario's graph the
way ``nashnet run`` starts its own children; and ``nashnet router``. With ``--credentials`` the
router holds the run's router certificate and ACL and every participant is its client. The repository's
docker-compose.yml is ``nashnet compose energy`` (tests/test_compose.py checks it is).

The YAML is written by hand (a few lines below) rather than with a YAML library: the
structure is fixed and small, and the package gains no dependency for it. Scalars are
JSON-quoted strings, which YAML reads as they are."""
from __future__ import annotations

import importlib.metadata
import json
import os
import re
from pathlib import Path

from .. import __version__
from ..core.keys import player_role
from ..runtime import zconf

IMAGE = f"nashnet:{__version__}"
BASE_DEFAULT = "python:3.11-slim-bookworm"
SCENARIOS_IN_IMAGE = "/app/scenarios"  # the package's bundled scenarios (docker/Dockerfile)
SCENARIO_MOUNT = "/app/scenario"  # where a scenario file from the host is mounted
# --router zenohd: the eclipse/zenoh tag of the zenoh installed here (the image installs the same wheels)
ZENOH_VERSION = importlib.metadata.version("eclipse-zenoh")
PORT = {"router": 7447, "jammer": 7448, "recorder": 7449, "coordinator": 7450}  # players: 7450 + i


def add_compose_args(p) -> None:
    from ..core.scenario import bundled_names

    p.add_argument("scenario", help="scenario .toml/.json (mounted into the containers), or a bundled "
                                    f"name (in the image): {', '.join(bundled_names())}")
    p.add_argument("--run", default="demo", help="run id shared by every service (default demo)")
    p.add_argument("--router", choices=["nashnet", "zenohd"], default="nashnet",
                   help="the router service: `nashnet router` from the nashnet image (default; nothing to "
                        f"pull) or zenohd from eclipse/zenoh:{ZENOH_VERSION}")
    p.add_argument("--image", default=IMAGE, help=f"the nashnet image's tag (default {IMAGE})")
    p.add_argument("--credentials", metavar="DIR",
                   help="authenticate the run: DIR/credentials/<role>.json (made here with openssl when "
                        "DIR has none), one secret per service, mutual TLS, the run's ACL, every "
                        "participant a client of `nashnet router` holding the run's router certificate")


def add_router_args(p) -> None:
    zconf.add_zenoh_args(p)


def router_main(args) -> int:
    from ..runtime.router import router_main as main

    return main(args)


def compose_main(args) -> int:
    import sys

    from .output import scenario_arg

    if not re.fullmatch(r"[A-Za-z0-9_-]+", args.run):
        print(f"nashnet compose: error: --run {args.run!r}: use letters, digits, _ and - (it is a key "
              f"segment and a file name)", file=sys.stderr)
        return 2
    if args.credentials and args.router != "nashnet":
        print("nashnet compose: error: --router zenohd: an authenticated run's router is `nashnet router`, "
              "which holds the run's router certificate and ACL: drop --router zenohd", file=sys.stderr)
        return 2
    sc = scenario_arg(args.scenario)  # a bad scenario is one line and exit 2 (ScenarioError)
    creds = None
    if args.credentials:
        try:
            creds = _credentials_dir(Path(args.credentials), sc.N)
        except ValueError as exc:
            print(f"nashnet compose: error: --credentials: {exc}", file=sys.stderr)
            return 2
    sys.stdout.write(to_yaml(compose_dict(sc, args.scenario, run=args.run, router=args.router, image=args.image,
                                          credentials=creds),
                             header=_header(args), common=common(args.image)))
    return 0


def _credentials_dir(d: Path, n_players: int) -> str:
    """The run's credentials files in ``d/credentials``, made now if there are none; returned as
    the compose file names the directory (relative to it, i.e. to the current directory)."""
    from ..runtime import credentials as cr

    files = d / cr.DIR_NAME
    if not (files / "launcher.json").exists():
        cr.generate(d, n_players, router=True)
    have = cr.load(files / "launcher.json", "launcher").players
    if have != n_players:
        raise ValueError(f"{files} holds credentials for {have} players, the scenario has {n_players}: "
                         f"give another directory")
    if not (files / f"{cr.ROUTER}.json").exists():  # made before routers had one; its CA key is gone
        raise ValueError(f"{files} has no {cr.ROUTER}.json (the run's router certificate): give another "
                         f"directory, and nashnet compose makes a fresh set there")
    return str(files) if files.is_absolute() else "./" + os.path.relpath(files).replace(os.sep, "/")


def _header(args) -> list[str]:
    cmd = f"nashnet compose {args.scenario}" + (f" --run {args.run}" if args.run != "demo" else "") + \
          (f" --router {args.router}" if args.router != "nashnet" else "") + \
          (f" --credentials {args.credentials}" if args.credentials else "")
    dials = ["Every nashnet process is a Zenoh peer that dials the router; gossip scouting then",
             "links the peers directly (multicast is off)."]
    if args.credentials:
        dials = ["Every nashnet process is a Zenoh client of the router, over mutual TLS with its own",
                 "credentials (a secret); the router holds the run's router certificate and ACL, so it",
                 "refuses, where it arrives, what a role puts on another role's keys."]
    return [
        f"Generated by `{cmd}`: one container per process of run {args.run!r}, reaching each",
        "other by service name.",
        *dials,
        "  docker compose up --exit-code-from coordinator   # everything, logs interleaved; returns the",
        "                                             # run's exit code (0: every count added up)",
        "  docker compose down",
        f"The MCAP goes to ./runs/{args.run}.mcap (`nashnet replay --check` reads it). The image is built",
        "from docker/Dockerfile; NASHNET_BASE picks its base image (default the official Python one).",
    ]


def _esc(s: str) -> str:
    """A user-supplied string as compose reads it literally: compose interpolates ``$``."""
    return s.replace("$", "$$")


def compose_dict(sc, scenario_arg: str, *, run: str = "demo", router: str = "nashnet",
                 image: str = IMAGE, credentials: str | None = None) -> dict:
    """The compose file as a dict. ``scenario_arg`` is what the user named: a bundled name is
    read from the image, a file is bind-mounted read-only into every nashnet container.

    ``credentials``: the host directory holding the run's ``<role>.json`` files. Then each
    service gets its own file as a secret (NASHNET_CREDENTIALS), every link is mutual TLS, and
    every participant is a Zenoh client of the router (``nashnet router`` with ``router.json``):
    behind a router a participant's ACL sees every message arrive from the router, so the
    router's ACL is the one that judges each sender, on the link it dialled (docs/security.md,
    "Behind routers")."""
    p = Path(scenario_arg)
    bundled = not p.exists()
    if bundled:
        in_image, coord_arg, mounts = f"{SCENARIOS_IN_IMAGE}/{scenario_arg}.toml", scenario_arg, []
    else:
        host = scenario_arg if p.is_absolute() else "./" + os.path.relpath(p).replace(os.sep, "/")
        in_image = f"{SCENARIO_MOUNT}/{p.name}"
        coord_arg, mounts = in_image, [f"{_esc(host)}:{_esc(in_image)}:ro"]
    N, rt = sc.N, sc.runtime
    proto, seed = ("tls" if credentials else "tcp"), "router"
    router_ep = f"{proto}/router:{PORT['router']}"
    seed_ep = router_ep

    def zflags(name, port):
        if credentials:  # a client of the router, listening nowhere
            return ["-m", "client", "-e", seed_ep, "--no-multicast-scouting"]
        return ["-l", f"{proto}/{name}:{port}", "-e", seed_ep, "--no-multicast-scouting"]
    env = {"NASHNET_RUN": run, "NASHNET_SCENARIO": _esc(in_image)}
    secrets: dict[str, dict] = {}

    def nashnet(command, *, role=None, environment=None, volumes=(), depends=None, extra=None):
        svc = {**common(image), "command": command}
        environment = dict(environment or {})
        if credentials and role:  # its own file only, at /run/secrets/<user>
            user = role.replace("/", "-")
            secrets[user] = {"file": f"{_esc(credentials.rstrip('/'))}/{user}.json"}
            svc["secrets"] = [user]
            environment["NASHNET_CREDENTIALS"] = f"/run/secrets/{user}"
        if environment:
            svc["environment"] = environment
        if list(volumes):
            svc["volumes"] = list(volumes)
        svc["depends_on"] = depends if depends is not None else {seed: {"condition": router_ready}}
        svc.update(extra or {})
        return svc

    services: dict[str, dict] = {}
    if router == "zenohd":
        # eclipse/zenoh's entrypoint is zenohd; its image has no shell or Python for a health check
        services["router"] = {"image": f"eclipse/zenoh:{ZENOH_VERSION}", "init": True,
                              "command": ["-l", router_ep, "--no-multicast-scouting"]}
        router_ready = "service_started"
    else:
        router_ready = "service_healthy"
        services["router"] = nashnet(["router", "-l", router_ep, "--no-multicast-scouting"], depends={},
                                     role="router" if credentials else None, extra={
            "healthcheck": {"test": ["CMD", "python", "-c", f"import socket; socket.create_connection(('router', "
                                                            f"{PORT['router']}), 1).close()"],
                            "interval": "1s", "timeout": "2s", "retries": 60}})
        del services["router"]["depends_on"]
    everyone = [player_role(i) for i in range(1, N + 1)]
    # with a jammer, it mirrors the hot traffic to the recorder in batches (docs/protocol.md, "Why a tap")
    # --exit-with-coordinator: every participant stays until the coordinator has gone, so that it
    # exits first and `up --exit-code-from coordinator` returns the run's exit code
    services["recorder"] = nashnet(["recorder", "--out", f"/runs/{run}.mcap", "--players", str(N), "--exit-with-coordinator",
                                    *(["--expect", "jammer", "--feed", "tap"] if rt.jammer else []),
                                    *zflags("recorder", PORT["recorder"])], role="recorder",
                                   environment=env, volumes=["./runs:/runs", *mounts])
    if rt.jammer:
        services["jammer"] = nashnet(["jammer", "--tap", "--exit-with-coordinator", "--peers", ",".join(everyone + ["recorder"]),
                                      *zflags("jammer", PORT["jammer"])], role="jammer", environment=env,
                                     volumes=mounts)
    for i in range(1, N + 1):
        nb = sorted(set(sc.graph.in_neighbours(i - 1).tolist()) | set(sc.graph.out_neighbours(i - 1).tolist()))
        peers = (["jammer"] if rt.jammer else []) + ["recorder"] + [player_role(j + 1) for j in nb]
        services[f"player{i}"] = nashnet(["player", "--exit-with-coordinator", *zflags(f"player{i}", PORT["coordinator"] + i)],
                                         role=player_role(i),
                                         environment={"NASHNET_ID": str(i), "NASHNET_PEERS": ",".join(peers), **env},
                                         volumes=mounts)
    # the coordinator only needs the others started: the start barrier (liveliness) waits for them
    deps = {s: {"condition": router_ready if s == seed else "service_started"} for s in services}
    # the coordinator listens on every interface, not on its name: `compose run coordinator`
    # starts it in a one-off container that does not answer to the service name (authenticated,
    # it is a client of the router and listens nowhere)
    services["coordinator"] = nashnet(["run", _esc(coord_arg), "--attach", "--run", run, "--out", "/runs",
                                       *zflags("0.0.0.0", PORT["coordinator"])], role="launcher",
                                      volumes=["./runs:/runs", *mounts], depends=deps)
    # no top-level `name:` (docker-compose 1.x rejects it): the project is named after the directory
    return {"services": services, **({"secrets": secrets} if secrets else {})}


def common(image: str = IMAGE) -> dict:
    """What every nashnet service has: the image, how to build it, and an init as PID 1
    (Python as PID 1 ignores SIGTERM, and `down` would wait 10 s for each container)."""
    return {"image": image,
            "build": {"context": ".", "dockerfile": "docker/Dockerfile",
                      "args": {"BASE": f"${{NASHNET_BASE:-{BASE_DEFAULT}}}"}},
            "init": True}


# ------------------------------------------------------------------------------ YAML

_PLAIN_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_.-]*$")


def _scalar(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return json.dumps(v)
    return json.dumps(str(v))  # a JSON string is a YAML double-quoted scalar


def _key(k: str) -> str:
    return k if _PLAIN_KEY.match(k) and k.lower() not in ("true", "false", "null", "yes", "no", "on", "off") \
        else json.dumps(k)


def _emit(obj, indent: int, out: list[str]) -> None:
    pad = "  " * indent
    for k, v in obj.items():
        if isinstance(v, dict):
            if v:
                out.append(f"{pad}{_key(k)}:")
                _emit(v, indent + 1, out)
            else:
                out.append(f"{pad}{_key(k)}: {{}}")
        elif isinstance(v, list):  # lists here hold scalars only: one flow sequence, as commands read
            out.append(f"{pad}{_key(k)}: [" + ", ".join(_scalar(x) for x in v) + "]")
        else:
            out.append(f"{pad}{_key(k)}: {_scalar(v)}")


def to_yaml(obj: dict, header: list[str] = (), common: dict | None = None) -> str:
    """``obj`` as block YAML. ``common``: the entries every nashnet service shares, written once
    as the extension field ``x-nashnet`` (an anchor) and merged into each service that has them
    all (``<<: *nashnet``), so the file reads as what differs between services."""
    out = [f"# {ln}".rstrip() for ln in header]
    for k, v in obj.items():
        if k != "services":
            out.append("")
            _emit({k: v}, 0, out)
    if common:
        out += ["", "x-nashnet: &nashnet"]
        _emit(common, 1, out)
    for k, v in obj.items():
        if k != "services":
            continue
        out += ["", "services:"]
        for n, (name, svc) in enumerate(v.items()):
            if n:
                out.append("")
            out.append(f"  {_key(name)}:")
            if common and all(svc.get(c) == cv for c, cv in common.items()):
                out.append("    <<: *nashnet")
                svc = {c: cv for c, cv in svc.items() if c not in common}
            _emit(svc, 2, out)
    return "\n".join(out).lstrip("\n") + "\n"
