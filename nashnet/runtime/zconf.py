"""Zenoh configuration of nashnet processes.

``add_zenoh_args`` adds zenoh-python's standard example flags (examples/common/common.py) to
a command; ``config_from_args`` turns them into a ``zenoh.Config``. ``loopback_config`` is
what local runs use: peer mode, multicast scouting off, gossip scouting on (so that peers
which all connect to one seed peer learn about and connect to each other), TCP on
127.0.0.1 only.

Zenoh defaults (checked with eclipse-zenoh 1.10.2, DEFAULT_CONFIG.json5): mode peer;
multicast scouting on (224.0.0.224:7446, autoconnect router|peer); gossip scouting on,
multihop off, autoconnect router|peer; a peer listens on ``tcp/[::]:0`` (every
interface) unless told otherwise, which is why ``loopback_config`` always sets
``listen/endpoints``. Connecting to an endpoint that is not up yet does not fail in peer
mode: ``zenoh.open`` returns after ~0.5 s and the connection is retried in the background.
"""

from __future__ import annotations

import argparse
import json
import random
import socket
from collections.abc import Iterable
from typing import Any

import zenoh

from .. import settings
from . import credentials

__all__ = [
    "add_zenoh_args",
    "config_from_args",
    "loopback_config",
    "loopback_endpoint",
    "free_ports",
    "local_links",
    "LOOPBACK",
]

LOOPBACK = "127.0.0.1"


def add_zenoh_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add zenoh-python's example flags to ``parser`` (and return it).

    ``-m/--mode {peer,client,router}``, ``-e/--connect ENDPOINT`` (repeatable),
    ``-l/--listen ENDPOINT`` (repeatable), ``-c/--config FILE`` (a Zenoh JSON5 config),
    ``--no-multicast-scouting``, ``--cfg KEY:VALUE`` (repeatable; VALUE is JSON5).
    Destinations: ``mode``, ``connect``, ``listen``, ``config``, ``no_multicast_scouting``, ``cfg``.
    """
    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", "-m", dest="mode", choices=["peer", "client", "router"], type=str,
                   help="The zenoh session mode.")
    g.add_argument("--connect", "-e", dest="connect", metavar="ENDPOINT", action="append", type=str,
                   help="Endpoints to connect to (repeatable), e.g. tcp/127.0.0.1:7447.")
    g.add_argument("--listen", "-l", dest="listen", metavar="ENDPOINT", action="append", type=str,
                   help="Endpoints to listen on (repeatable).")
    g.add_argument("--config", "-c", dest="config", metavar="FILE", type=str,
                   help="A zenoh configuration file (JSON5).")
    g.add_argument("--no-multicast-scouting", dest="no_multicast_scouting", default=False,
                   action="store_true", help="Disable multicast scouting.")
    g.add_argument("--credentials", dest="credentials", metavar="FILE", default=settings.get().credentials,
                   help="this role's credentials file (credentials/<role>.json of the run): mutual TLS "
                        "and the run's access control; tcp/ endpoints become tls/ [env NASHNET_CREDENTIALS]")
    g.add_argument("--cfg", dest="cfg", metavar="CFG", default=[], action="append", type=str,
                   help="Arbitrary configuration changes as colon-separated KEY:VALUE pairs, where KEY "
                        "is a config path and VALUE a JSON5 value, e.g. "
                        "--cfg='transport/unicast/max_links:2' (repeatable).")
    return parser


def _insert(conf: zenoh.Config, key: str, value_json5: str, what: str) -> None:
    try:
        conf.insert_json5(key, value_json5)
    except Exception as e:  # zenoh.ZError: unknown key or wrong type
        raise ValueError(f"{what}: cannot set zenoh config {key!r} to {value_json5}: {e}") from None


def config_from_args(args: argparse.Namespace, base: zenoh.Config | None = None) -> zenoh.Config:
    """Build the ``zenoh.Config`` from the flags of :func:`add_zenoh_args`.

    Start from ``--config FILE`` if given, else from ``base`` (e.g. a :func:`loopback_config`),
    else from zenoh's defaults; then apply ``--mode``, ``--connect``, ``--listen``,
    ``--no-multicast-scouting`` and finally each ``--cfg KEY:VALUE`` in order.
    Unlike the zenoh-python example, ``--cfg`` splits at the first colon only, so values may
    contain colons (``--cfg 'connect/endpoints:["tcp/127.0.0.1:7447"]'``).
    Raises ValueError with the offending flag for bad input.
    """
    path = getattr(args, "config", None)
    if path is not None:
        try:
            conf = zenoh.Config.from_file(path)
        except Exception as e:
            raise ValueError(f"--config {path}: {e}") from None
    elif base is not None:
        conf = base
    else:
        conf = zenoh.Config()
    mode = getattr(args, "mode", None)
    if mode is not None:
        _insert(conf, "mode", json.dumps(mode), "--mode")
    connect = getattr(args, "connect", None)
    if connect is not None:
        _insert(conf, "connect/endpoints", json.dumps(list(connect)), "--connect")
    listen = getattr(args, "listen", None)
    if listen is not None:
        _insert(conf, "listen/endpoints", json.dumps(list(listen)), "--listen")
    if getattr(args, "no_multicast_scouting", False):
        _insert(conf, "scouting/multicast/enabled", "false", "--no-multicast-scouting")
    for item in getattr(args, "cfg", None) or []:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ValueError(f"--cfg: expected KEY:VALUE, got {item!r}")
        _insert(conf, key, value, f"--cfg {item!r}")
    path = getattr(args, "credentials", None)
    if path:
        secure(conf, credentials.load(path, _role_of_args(args)))
    return conf


def _role_of_args(args) -> str | None:
    """The role a command runs as, to check a credentials file against (None: not checked)."""
    if getattr(args, "id", None):
        return f"player/{args.id}"
    name = getattr(getattr(args, "fn", None), "__name__", "")
    return {"cmd_jammer": "jammer", "cmd_recorder": "recorder", "cmd_run": "launcher",
            "router_main": credentials.ROUTER}.get(name)


def secure(conf: zenoh.Config, creds: "credentials.RoleCredentials") -> zenoh.Config:
    """Log in as ``creds.role`` over mutual TLS and hold the run's ACL. Every ``tcp/`` endpoint
    becomes ``tls/``: a plain TCP link would carry no identity, so the ACL would refuse it all."""
    for key in ("listen/endpoints", "connect/endpoints"):
        try:
            eps = json.loads(conf.get_json(key))
        except Exception:  # noqa: BLE001 - absent or per-mode: leave Zenoh's default
            continue
        tls = lambda es: [("tls/" + e[4:]) if isinstance(e, str) and e.startswith("tcp/") else e for e in es]  # noqa: E731
        if isinstance(eps, dict):  # per mode, as in Zenoh's defaults
            eps = {m: tls(v) if isinstance(v, list) else v for m, v in eps.items()}
        elif isinstance(eps, list):
            eps = tls(eps)
        _insert(conf, key, json.dumps(eps), key)
    for key, value in credentials.zenoh_entries(creds).items():
        _insert(conf, key, value, "--credentials")
    return conf


def loopback_endpoint(port: int) -> str:
    """``tcp/127.0.0.1:<port>``."""
    return f"tcp/{LOOPBACK}:{int(port)}"


def loopback_config(listen_port: int | None, connect_ports: Iterable[int] = (), *,
                    mode: str = "peer", timestamping: bool = False,
                    scouting_delay_ms: int | None = None,
                    extra: dict[str, Any] | None = None,
                    creds: "credentials.RoleCredentials | None" = None) -> zenoh.Config:
    """Config of a local nashnet process: loopback TCP only, multicast off, gossip on.

    listen_port:    port to listen on at 127.0.0.1 (None: an ephemeral port, still on 127.0.0.1).
    connect_ports:  ports of peers (e.g. the seed) to connect to at 127.0.0.1.
    timestamping:   set ``timestamping/enabled`` so that ``sample.timestamp`` is filled in.
    scouting_delay_ms: zenoh's ``scouting/delay`` (default 500 ms in peer mode: ``zenoh.open``
                    may wait that long for gossip-discovered peers; 0 makes open return at once).
    extra:          further ``{config_path: value}`` entries (values are JSON-encoded).
    creds:          a role's credentials: mutual TLS (endpoints become ``tls/``) and the run's ACL.
    """
    conf = zenoh.Config()
    _insert(conf, "mode", json.dumps(mode), "mode")
    _insert(conf, "listen/endpoints", json.dumps([loopback_endpoint(listen_port or 0)]), "listen")
    _insert(conf, "connect/endpoints", json.dumps([loopback_endpoint(p) for p in connect_ports]), "connect")
    _insert(conf, "scouting/multicast/enabled", "false", "multicast")
    _insert(conf, "scouting/gossip/enabled", "true", "gossip")
    if timestamping:
        _insert(conf, "timestamping/enabled", "true", "timestamping")
    if scouting_delay_ms is not None:
        _insert(conf, "scouting/delay", json.dumps(int(scouting_delay_ms)), "scouting/delay")
    for key, value in (extra or {}).items():
        _insert(conf, key, json.dumps(value), key)
    return secure(conf, creds) if creds is not None else conf


# a child dials listeners that may not be up yet (its peers start beside it): Zenoh retries after
# 1 s, then 2 s, 4 s; on loopback 0.1 s, up to 1 s, costs nothing and starts a run seconds sooner
FAST_RETRY = "connect/retry:{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2}"
# gossip stays on (a process still tells its peers where it listens: `nashnet attach` and tools
# that know only the seed find the participants), but no child dials what gossip tells it of
NO_AUTOCONNECT = "scouting/gossip/autoconnect:{router: [], peer: []}"


def links_layout() -> str:
    """``NASHNET_LINKS`` (nashnet.settings): "topology" (the default, :func:`local_links`) or "mesh"."""
    from .. import settings

    return settings.get().links


def local_links(neighbours: dict[str, Iterable[str]], jammer: bool, recorder: bool) -> dict[str, list[str]]:
    """Who dials whom in a local run, so that its links follow who talks to whom (no mesh).

    ``neighbours``: player role -> the player roles it exchanges estimates or flags with (in-
    and out-neighbours; symmetric). Returns role -> the roles whose listeners it connects to,
    besides the launcher's, which every process dials (start, status, reports); gossip stays on
    but connects nobody (:data:`NO_AUTOCONNECT`). A player dials the
    jammer and the recorder, and each neighbour with a smaller number (one link a pair: the
    other side listens); the jammer dials the recorder. Players talk to each other directly
    only for flags (and, with no jammer, estimates): a Zenoh peer does not route between its
    peers, so every pair that exchanges data needs its own link.
    """
    def num(role: str) -> int:
        return int(role.split("/")[1])

    plan: dict[str, list[str]] = {}
    if recorder:
        plan["recorder"] = []
    if jammer:
        plan["jammer"] = ["recorder"] if recorder else []
    for role, nb in neighbours.items():
        plan[role] = (["jammer"] if jammer else []) + (["recorder"] if recorder else []) + \
            sorted((j for j in set(nb) if j != role and num(j) < num(role)), key=num)
    return plan


EPHEMERAL_RANGE_FILE = "/proc/sys/net/ipv4/ip_local_port_range"
LISTEN_PORT_FLOOR = 20000  # listeners are chosen from here up to the start of the ephemeral range


def _ephemeral_start() -> int | None:
    try:
        with open(EPHEMERAL_RANGE_FILE) as fh:
            return int(fh.read().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def free_ports(n: int) -> list[int]:
    """``n`` distinct free TCP ports on 127.0.0.1, for listeners.

    Taken below the kernel's ephemeral range where it is known (Linux): a port that the kernel
    handed out for ``bind(0)`` can be handed out again at once as the source port of some
    outgoing connection -- a run's peers open dozens -- and the listener that wanted it then
    fails with "Address already in use". Below that range only
    another process that binds the same number by hand can take it. All candidates are bound
    together, so the ports are distinct.
    """
    socks: list[socket.socket] = []
    top = _ephemeral_start()
    try:
        if top is not None and top - LISTEN_PORT_FLOOR >= 4 * n:
            for port in random.sample(range(LISTEN_PORT_FLOOR, top), min(top - LISTEN_PORT_FLOOR, 64 * n)):
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                try:
                    s.bind((LOOPBACK, port))
                except OSError:
                    s.close()
                    continue
                socks.append(s)
                if len(socks) == n:
                    break
        while len(socks) < n:  # no range known, or (hardly) that many taken: the kernel's choice
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind((LOOPBACK, 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def wait_port(port: int, timeout: float = 15.0, host: str = LOOPBACK) -> None:
    """Block until something accepts TCP connections on ``host:port`` (a peer's listener is up)."""
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex((host, port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(f"nothing listens on {host}:{port} after {timeout:.0f} s")
