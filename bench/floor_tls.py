"""The bare lockstep floor with the transport nashnet runs on by default: mutual TLS.

The floor tool ``zenoh_lockstep_floor.py`` (an external anchor, see ``_common.py``) runs nashnet's process topology with no algorithm
over plain TCP. nashnet's default links are mutual TLS with a per-run CA (nashnet.runtime.
credentials), and that costs CPU on every message event. This runs the same tool's relay and
players, unchanged, with each process's links made ``tls/`` and logged in with that role's
certificate (the relay as ``jammer``, player i as ``player-i``), so that the floor is measured
with the transport the default run must have. No ACL: its rules name nashnet's keys (and in an
A/B of nashnet with and without it, docs/performance.md, it cost nothing this machine resolves).

    python bench/floor_tls.py [--players 5] [--steps 3000] [--relay per-edge|per-receiver] [--json]

Used by ``bench_floor.py --tls-floor``. Prints the slowest player's steps/s, like the tool.
"""
import json
import os
import tempfile

from _common import import_floor, parser  # noqa: E402

bare = import_floor()  # the external floor tool (exits with the reason when it is not there)


from nashnet.runtime import credentials  # noqa: E402


CREDS_ENV = "NASHNET_FLOOR_TLS_CREDENTIALS"  # the run's credentials directory, for the spawned processes
_relay, _player = bare.relay, bare.player  # the tool's own


def _secure(role: str) -> None:
    """Make every config the tool builds in this process a mutual-TLS one, as ``role``."""
    creds_dir = os.environ[CREDS_ENV]
    creds = credentials.load(os.path.join(creds_dir, f"{credentials.user_of(role)}.json"), role)
    plain = bare.config

    def config(listen=None, connect=None):
        tls = lambda es: [e.replace("tcp/", "tls/", 1) for e in es] if es else es  # noqa: E731
        c = plain(tls(listen), tls(connect))
        c.insert_json5("transport/link/tls", json.dumps(creds.tls()))
        return c
    bare.config = config


def measure_with(relay, player, *args) -> dict:
    """The tool's own ``measure`` with its process targets swapped for ``relay`` and ``player``
    (module-level functions: the spawned processes import them by name), then restored."""
    bare.relay, bare.player = relay, player
    try:
        return bare.measure(*args)
    finally:
        bare.relay, bare.player = _relay, _player


def relay(*args):
    _secure("jammer")
    _relay(*args)


def player(port, i, *args):
    _secure(f"player/{i}")
    _player(port, i, *args)


def measure(N=5, steps=3000, relay_kind="per-edge") -> dict:
    """The tool's own ``measure``, its processes logged in over mTLS (per-run credentials): its
    targets are swapped for the wrappers above, which the spawned processes import by name."""
    os.environ[CREDS_ENV] = str(credentials.generate(tempfile.mkdtemp(prefix="nashnet-floor-tls-"), N).dir)
    return {**measure_with(relay, player, N, steps, "ring_chords", "callback", relay_kind), "transport": "mtls"}


def main():
    ap = parser(__doc__, players=5, steps=3000, json=True)
    ap.add_argument("--relay", choices=("per-edge", "per-receiver"), default="per-edge")
    a = ap.parse_args()
    res = measure(a.players, a.steps, a.relay)
    print(json.dumps(res) if a.json else
          f"floor over mTLS: N={res['players']} ({res['edges']} edges), relay {res['relay']}: "
          f"{res['steps_per_s']:.0f} steps/s")


if __name__ == "__main__":
    main()
