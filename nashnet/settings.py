"""Every ``NASHNET_*`` environment variable nashnet reads, in one typed, frozen record.

``get()`` parses the environment once and hands back the same :class:`Settings` until a
``NASHNET_*`` variable changes (a test's ``monkeypatch.setenv``, a benchmark's A/B around a
launch); modules read ``settings.get().<field>`` where they used to read ``os.environ``. A bad
value is a :class:`SettingsError`: one line naming the variable and what it accepts (the CLI
prints it and exits 2, like a bad scenario field).

``SPECS`` is the table docs/settings.md shows (tests/test_settings.py keeps the two equal, and
fails if a module outside this one reads a ``NASHNET_*`` variable itself). Kinds:

- ``deploy``: what a container or a hand-started process is given (compose sets these);
- ``internal``: set by nashnet's launcher for the processes it spawns, not by users;
- ``switch``: a choice tests and benchmarks flip, with the default the one that ships.
  (The benchmarks' other A/Bs patch the code they measure instead: ``bench/_common.py``.)
"""
from __future__ import annotations

import os
import threading
from dataclasses import dataclass, fields

from .core.errors import ScenarioError

PREFIX = "NASHNET_"


class SettingsError(ScenarioError):
    """A ``NASHNET_*`` variable with a value nashnet cannot use: names it and what it accepts."""


@dataclass(frozen=True)
class Spec:
    env: str           # the variable
    field: str         # Settings' attribute
    parse: str         # "str" | "int" | "float" | "bool" | "choice:a|b"
    default: object
    kind: str          # deploy | internal | switch
    read_by: str       # the module that uses it
    doc: str


SPECS: tuple[Spec, ...] = (
    Spec("NASHNET_SCENARIO", "scenario", "str", None, "deploy", "runtime/node.py, recorder/process.py",
         "scenario file of a player, jammer or recorder process (`--scenario`)"),
    Spec("NASHNET_RUN", "run", "str", "default", "deploy", "runtime/node.py, recorder/process.py",
         "run id, the key prefix `nashnet/<run>` (`--run`)"),
    Spec("NASHNET_ID", "player_id", "int", 0, "deploy", "agents/player.py", "this player's number, 1..N (`--id`)"),
    Spec("NASHNET_PEERS", "peers", "str", "", "deploy", "agents/player.py",
         "comma-separated roles to wait for before step 0 (`--peers`)"),
    Spec("NASHNET_START_TIMEOUT", "start_timeout", "float", 60.0, "deploy", "runtime/node.py",
         "seconds to wait for every participant and the start signal (`--start-timeout`)"),
    Spec("NASHNET_CREDENTIALS", "credentials", "str", None, "deploy", "runtime/credentials.py, runtime/zconf.py",
         "this role's credentials file: mutual TLS and access control (`--credentials`)"),
    Spec("NASHNET_PARENT_PID", "parent_pid", "int", None, "internal", "runtime/orphan.py",
         "the launcher's pid; a child whose launcher is gone stops itself"),
    Spec("NASHNET_STALL_TIMEOUT", "stall_timeout", "float", 30.0, "deploy", "agents/lockstep.py",
         "seconds a lockstep player waits for a step's estimates before it fails the run"),
    Spec("NASHNET_SCHED", "sched", "choice:batch|normal", "batch", "switch", "runtime/tuning.py",
         "`normal` keeps the OS's default scheduling policy instead of SCHED_BATCH for lockstep"),
    Spec("NASHNET_RECORD_FEED", "record_feed", "choice:tap|direct", "tap", "switch", "runtime/launcher.py",
         "`direct`: the recorder subscribes to the players itself instead of the jammer's tap"),
    Spec("NASHNET_RECORD_ENCODING", "record_encoding", "choice:json|msgpack", "json", "deploy", "recorder/process.py",
         "the MCAP's message encoding: `json` (Foxglove, Lichtblick decode it) or the wire's `msgpack` (`--encoding`)"),
    Spec("NASHNET_RECORD_JSON_AT", "record_json_at", "choice:close|live", "close", "switch", "recorder/process.py",
         "when a json record is made: `close` (the wire's bytes while the run is on, JSON when it ends) or `live` "
         "(JSON as messages arrive, at ~4x the recorder's CPU a message; docs/recording.md)"),
    Spec("NASHNET_RECORD_PRIORITY", "record_priority", "choice:normal|idle", "normal", "switch", "recorder/process.py",
         "`idle`: the recorder's writer runs in the CPU's idle time (SCHED_IDLE): a faster recorded run on a machine "
         "nothing else keeps busy; under other sustained load the record's end waits for it (docs/recording.md)"),
    Spec("NASHNET_RECORD_FOXGLOVE", "record_foxglove", "int", None, "internal", "recorder/process.py",
         "the port of the recorder's live Foxglove server, set by `nashnet run --foxglove PORT`"),
    Spec("NASHNET_LINKS", "links", "choice:topology|mesh", "topology", "switch", "runtime/zconf.py, runtime/launcher.py",
         "`mesh`: every local process a gossiping peer linked to every other, instead of links that follow the run's topology"),
    Spec("NASHNET_SHM", "shm", "choice:off|on", "off", "switch", "runtime/tuning.py",
         "`on` keeps Zenoh's shared memory (a 16 MB pool per process at the first large message)"),
    Spec("NASHNET_MCAP_BATCH", "mcap_batch", "bool", True, "switch", "recorder/mcap_log.py",
         "`0`: the MCAP writer writes message by message instead of its batched fast path"),
)

# Read by something other than nashnet's Python (listed in docs/settings.md, not parsed here)
OTHER: tuple[tuple[str, str, str], ...] = (
    ("NASHNET_BASE", "docker compose (docker-compose.yml, `nashnet compose`)", "base image of the nashnet image build"),
    ("NASHNET_FLOOR_DIR", "bench/_common.py", "folder of the external benchmark anchors (the bare Zenoh floor, DISROPT)"),
    ("NASHNET_FLOOR_TLS_CREDENTIALS", "bench/floor_tls.py", "internal to that benchmark's spawned processes"),
    ("NASHNET_DOCKER_INSTALL", "tests/test_docker.py", "`1`: the Docker test may apt-get install an engine"),
    ("NASHNET_BENCH_PATCH", "bench/_ab/sitecustomize.py", "the patches of a benchmark's A/B (`--ab-patch`), in the processes it starts"),
)


@dataclass(frozen=True)
class Settings:
    scenario: str | None = None
    run: str = "default"
    player_id: int = 0
    peers: str = ""
    start_timeout: float = 60.0
    credentials: str | None = None
    parent_pid: int | None = None
    stall_timeout: float = 30.0
    sched: str = "batch"
    record_feed: str = "tap"
    record_encoding: str = "json"
    record_json_at: str = "close"
    record_priority: str = "normal"
    record_foxglove: int | None = None
    links: str = "topology"
    shm: str = "off"
    mcap_batch: bool = True


_TRUE, _FALSE = {"1", "true", "yes", "on"}, {"0", "false", "no", "off"}


def _parse(spec: Spec, raw: str):
    text = raw.strip()
    if text == "" and spec.parse != "str":
        return spec.default  # an empty variable (compose's `FOO=`) is an unset one
    if spec.parse == "str":
        return raw if raw != "" or spec.default == "" else spec.default
    if spec.parse in ("int", "float"):
        try:
            value = int(text) if spec.parse == "int" else float(text)
        except ValueError:
            raise SettingsError(spec.env, f"{raw!r} is not {'an integer' if spec.parse == 'int' else 'a number'}; "
                                          f"unset it for the default ({spec.default})") from None
        if spec.parse == "float" and not (value >= 0 and value != float("inf")):
            raise SettingsError(spec.env, f"{raw!r} must be a finite number >= 0; unset it for the default ({spec.default})")
        return value
    if spec.parse == "bool":
        if text.lower() in _TRUE:
            return True
        if text.lower() in _FALSE:
            return False
        raise SettingsError(spec.env, f"{raw!r} is not 1 or 0; unset it for the default ({int(spec.default)})")
    choices = spec.parse.split(":", 1)[1].split("|")
    if text not in choices:
        raise SettingsError(spec.env, f"{raw!r} is not one of {', '.join(choices)}; unset it for the default "
                                      f"({spec.default})")
    return text


def from_environ(environ=None) -> Settings:
    """Settings parsed from ``environ`` (default ``os.environ``); no caching."""
    env = os.environ if environ is None else environ
    return Settings(**{s.field: _parse(s, env[s.env]) for s in SPECS if s.env in env})


_lock = threading.Lock()
_cached: tuple[tuple, Settings] | None = None


def get() -> Settings:
    """This process's settings: parsed on first use, parsed again only if a ``NASHNET_*``
    variable has changed since (cheap: the call sites are start-up and per-run paths)."""
    global _cached
    key = tuple(sorted((k, v) for k, v in os.environ.items() if k.startswith(PREFIX)))
    with _lock:
        if _cached is None or _cached[0] != key:
            _cached = (key, from_environ())
        return _cached[1]


def hand_down(field: str, value) -> None:
    """Set ``field`` for the processes this one starts from now on (their environment is this
    one's): how ``nashnet run --foxglove PORT`` tells the recorder it spawns."""
    spec = next((s for s in SPECS if s.field == field), None)
    if spec is None:
        raise KeyError(f"no setting {field!r}")
    os.environ[spec.env] = str(value)


def markdown_table() -> str:
    """The table of docs/settings.md, generated from ``SPECS`` and ``OTHER``."""
    rows = ["| variable | kind | default | read by | what |", "|---|---|---|---|---|"]
    for s in SPECS:
        default = ("unset" if s.default is None else "empty" if s.default == "" else
                   f"`{int(s.default) if isinstance(s.default, bool) else s.default}`")
        values = s.parse.split(":", 1)[1].replace("|", " \\| ") if s.parse.startswith("choice:") else s.parse
        rows.append(f"| `{s.env}` | {s.kind} | {default} ({values}) | {s.read_by} | {s.doc} |")
    for env, read_by, doc in OTHER:
        rows.append(f"| `{env}` | other | | {read_by} | {doc} |")
    return "\n".join(rows)


assert [s.field for s in SPECS] == [f.name for f in fields(Settings)], "SPECS and Settings list the same fields"
assert all(getattr(Settings(), s.field) == s.default for s in SPECS), "SPECS and Settings agree on every default"
