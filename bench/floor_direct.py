"""The bare lockstep floor with no man in the middle: every estimate one hop, sender to receiver.

The floor tool ``zenoh_lockstep_floor.py`` (an external anchor, see ``_common.py``) runs nashnet's process topology through a relay.
DISROPT (the anchor a user would pick instead) has no relay: each agent sends straight to its
out-neighbours. This runs the same tool's players, unchanged, with each subscription to the
relay's ``p/in/<i>/<j>`` made on the sender's own key ``p/out/<j>`` instead, so Zenoh carries
every estimate from its sender to each receiver directly (one put a player and step, one
delivery per edge). The tool's relay process is replaced by a seed peer that relays nothing:
the players find each other through it (gossip scouting) and it leaves when they have.
It bounds what any Zenoh implementation of the players alone can reach, with no jammer.

    python bench/floor_direct.py [--players 5] [--steps 3000] [--tls] [--json]

--tls: every link mutual TLS with per-run certificates, as ``floor_tls.py`` makes them (nashnet's
default transport; the seed logs in as the jammer would).
Used by ``bench_floor.py --no-jammer``. Prints the slowest player's steps/s, like the tool.
"""
import json
import os
import tempfile
import time

from _common import import_floor, parser  # noqa: E402

bare = import_floor()  # the external floor tool (exits with the reason when it is not there)

import floor_tls  # noqa: E402
import zenoh  # noqa: E402

_player = bare.player  # the tool's own


class _Direct:
    """A session whose subscriptions to the relay's per-edge keys are made on the sender's key."""

    def __init__(self, session):
        self._s = session

    def declare_subscriber(self, key, handler):
        parts = key.split("/")
        if len(parts) == 4 and parts[:2] == ["p", "in"]:  # p/in/<i>/<j> -> p/out/<j>
            key = f"p/out/{parts[3]}"
        return self._s.declare_subscriber(key, handler)

    def __getattr__(self, name):
        return getattr(self._s, name)


class _Zenoh:
    """The zenoh module as the tool's player sees it here: ``open`` gives a direct session."""

    def __getattr__(self, name):
        return getattr(zenoh, name)

    @staticmethod
    def open(config):
        return _Direct(zenoh.open(config))


def seed(port, N, edges, steps, per_receiver, ready):
    """The relay's place in the tool: a peer that listens, forwards nothing, and leaves once
    every player has been connected and gone."""
    if os.environ.get(floor_tls.CREDS_ENV):
        floor_tls._secure("jammer")
    s = zenoh.open(bare.config(listen=[f"tcp/127.0.0.1:{port}"]))
    ready.set()
    seen = 0
    while True:
        time.sleep(0.1)
        now = len(list(s.info.peers_zid()))
        seen = max(seen, now)
        if seen >= N and now == 0:
            break
    s.close()


def player(port, i, N, edges, steps, mode, per_receiver, results):
    if os.environ.get(floor_tls.CREDS_ENV):
        floor_tls._secure(f"player/{i}")
    bare.zenoh = _Zenoh()
    _player(port, i, N, edges, steps, mode, False, results)


def measure(N=5, steps=3000, tls=False) -> dict:
    """The tool's own ``measure`` with its targets swapped for the seed and the direct player,
    which the spawned processes import by name (the credentials reach them through the environment)."""
    if tls:
        os.environ[floor_tls.CREDS_ENV] = str(floor_tls.credentials.generate(
            tempfile.mkdtemp(prefix="nashnet-floor-tls-"), N).dir)
    try:
        return {**floor_tls.measure_with(seed, player, N, steps, "ring_chords", "callback", "per-edge"),
                "relay": "none", "transport": "mtls" if tls else "tcp"}
    finally:
        os.environ.pop(floor_tls.CREDS_ENV, None)


def main():
    ap = parser(__doc__, players=5, steps=3000, json=True)
    ap.add_argument("--tls", action="store_true")
    a = ap.parse_args()
    res = measure(a.players, a.steps, a.tls)
    print(json.dumps(res) if a.json else
          f"floor with no relay ({res['transport']}): N={res['players']} ({res['edges']} edges): "
          f"{res['steps_per_s']:.0f} steps/s")


if __name__ == "__main__":
    main()
