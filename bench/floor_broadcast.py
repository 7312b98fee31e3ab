"""The bare lockstep floor with a broadcasting relay: one put a step, for every receiver at once.

The jammer's relay (and the floor tool's ``--relay per-receiver``) sends one bundle per receiver
and step, N puts a step, on the process every step waits for. This is the last relay design that
keeps the man in the middle and one process per player: the relay waits for all N estimates of a
step and puts them once, on ``p/in/all``; Zenoh fans that one put out to the N players in Rust,
and each player keeps its in-neighbours' estimates and drops the rest. It bounds what a
broadcasting jammer could reach. (It is also a different privacy model, which is why it is
measured here and not built: every player would receive every player's estimate.)

The tool's players run unchanged: their subscription to ``p/in/<i>`` is made on ``p/in/all``
and the handler is given only i's in-neighbours' part of each broadcast (that filter is work a
real player would do too).

    python bench/floor_broadcast.py [--players 5] [--steps 3000] [--json]

Used by ``bench_floor.py --broadcast``. Prints the slowest player's steps/s, like the tool.
"""
import json
import threading
import time

from _common import import_floor, parser  # noqa: E402

bare = import_floor()  # the external floor tool (exits with the reason when it is not there)

import floor_tls  # noqa: E402
import zenoh  # noqa: E402

_player = bare.player  # the tool's own
ALL = "p/in/all"


class _Sample:
    """A sample as the tool's handler reads one: ``sample.payload.to_bytes()``."""

    def __init__(self, b: bytes):
        self.payload, self._b = self, b

    def to_bytes(self) -> bytes:
        return self._b


class _Fn:
    """What ``handlers.Callback`` gives the tool's player here: its function, kept for the filter."""

    def __init__(self, fn, indirect=True):
        self.fn = fn


class _Filtered:
    """A session whose subscription to ``p/in/<i>`` is one to the broadcast, its samples cut
    down to the estimates of i's in-neighbours before the tool's handler sees them."""

    def __init__(self, session, edges):
        self._s, self._edges = session, edges

    def declare_subscriber(self, key, handler):
        i = int(key.split("/")[2])
        mine, fn = {j for a, j in self._edges if a == i}, handler.fn
        size, head = bare.HEAD.size + 8 * bare.DIM, bare.HEAD

        def on(sample):
            b = sample.payload.to_bytes()
            fn(_Sample(b"".join(b[o:o + size] for o in range(0, len(b), size) if head.unpack_from(b, o)[0] in mine)))
        return self._s.declare_subscriber(ALL, zenoh.handlers.Callback(on, indirect=False))

    def __getattr__(self, name):
        return getattr(self._s, name)


class _Handlers:
    Callback = _Fn

    def __getattr__(self, name):
        return getattr(zenoh.handlers, name)


class _Zenoh:
    """The zenoh module as the tool's player sees it here: ``open`` gives a filtered session."""

    handlers = _Handlers()

    def __init__(self, edges):
        self._edges = edges

    def __getattr__(self, name):
        return getattr(zenoh, name)

    def open(self, config):
        return _Filtered(zenoh.open(config), self._edges)


def relay(port, N, edges, steps, per_receiver, ready):
    """The relay, broadcasting: a step's N estimates, once all are in, in one put."""
    s = zenoh.open(bare.config(listen=[f"tcp/127.0.0.1:{port}"]))
    pub = s.declare_publisher(ALL, congestion_control=zenoh.CongestionControl.BLOCK)
    pending, count, lock = {}, [0], threading.Lock()

    def on(sample):
        b = sample.payload.to_bytes()
        _, k = bare.HEAD.unpack_from(b)
        out = None
        with lock:
            count[0] += 1
            got = pending.setdefault(k, [])
            got.append(b)
            if len(got) == N:
                del pending[k]
                out = b"".join(got)
        if out is not None:
            pub.put(out)

    sub = s.declare_subscriber("p/out/*", zenoh.handlers.Callback(on, indirect=False))
    ready.set()
    while count[0] < N * steps:
        time.sleep(0.01)
    time.sleep(0.3)
    sub.undeclare()
    s.close()


def player(port, i, N, edges, steps, mode, per_receiver, results):
    bare.zenoh = _Zenoh(edges)
    _player(port, i, N, edges, steps, mode, True, results)


def measure(N=5, steps=3000) -> dict:
    """The tool's own ``measure`` with its targets swapped for the broadcasting relay and the
    filtered player, which the spawned processes import by name."""
    return {**floor_tls.measure_with(relay, player, N, steps, "ring_chords", "callback", "per-receiver"),
            "relay": "broadcast"}


def main():
    ap = parser(__doc__, players=5, steps=3000, json=True)
    a = ap.parse_args()
    res = measure(a.players, a.steps)
    print(json.dumps(res) if a.json else
          f"floor with a broadcasting relay: N={res['players']} ({res['edges']} edges): "
          f"{res['steps_per_s']:.0f} steps/s")


if __name__ == "__main__":
    main()
