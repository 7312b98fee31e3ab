"""The lockstep hot path warm, in one process, with no Zenoh: a player's step (one bundle of its
in-neighbours' estimates in, its next estimate out), the jammer's step (N estimates in, the
bundles out) and a player's step with no jammer (one estimate in per in-edge, on its own
callback), against the strict decode of one bundle measured in the same run as the anchor.

    python bench/bench_hotpath.py [--players 5] [--rounds 7] [--cold MB]

Warm numbers understate what a step costs in a run, where six processes share two cores and
their caches (docs/performance.md, "Where a step goes"); compare them as ratios to the anchor. ``--cold MB``
writes over MB of memory before each call, so that a call finds its code and data evicted from
the caches as in a run, and reports each call's median: the closer proxy for what a run pays.
"""
import asyncio
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import parser  # noqa: E402
from bench_lockstep import scenario  # noqa: E402
from nashnet.attacker.jammer import Jammer  # noqa: E402
from nashnet.core import wire  # noqa: E402
from nashnet.core.keys import Keys  # noqa: E402

try:
    from nashnet.agents.lockstep import LockstepPlayer

    def lockstep_player(node, sc, jammer: bool):
        """Player 1, lockstep, carrier detection."""
        return LockstepPlayer(node, sc, 1, "carrier", jammer, 0.1)
except ImportError:  # a tree from before the per-mode split (an A/B through PYTHONPATH)
    from nashnet.agents.player import Player

    def lockstep_player(node, sc, jammer: bool):
        return Player(node, sc, 1, "lockstep", "carrier", jammer, 0.1, 100, 0.1)


class _Pub:
    count = 0

    def put(self, data: bytes) -> None:
        self.count += 1


class _Node:
    """What a player and the jammer use of a Node, minus Zenoh: puts are counted and dropped."""

    def __init__(self, keys, loop):
        self.keys, self.loop, self.rejected, self._pubs = keys, loop, wire.RejectCounter(), {}

    def publisher(self, key):
        return self._pubs.setdefault(key, _Pub())

    def subscribe_direct(self, key, handler):
        pass

    subscribe_pumped = subscribe_direct

    def status(self, k, t, data):
        pass

    def fail(self, error):
        raise RuntimeError(error)


def estimate(N, j, k):
    return wire.Estimate(run="bench", src=j, k=k, t=k * 0.01, x=np.arange(N, dtype=float) + j,
                         psi_in=np.zeros(N, np.int8), psi_out=np.zeros(N, np.int8)).encode()


def _timed(calls, arg_list, thrash) -> float:
    """us a call: the loop's mean warm, or with ``thrash`` (an array written over before each
    call) the median of each call's own time."""
    if thrash is None:
        t = time.perf_counter()
        for a in arg_list:
            calls(*a)
        return (time.perf_counter() - t) / len(arg_list) * 1e6
    each = []
    clock = time.perf_counter_ns
    for a in arg_list:
        thrash += 1.0
        t = clock()
        calls(*a)
        each.append(clock() - t)
    return float(np.median(each)) / 1e3


async def measure(N: int, rounds: int, per_round: int = 2000, cold_mb: float = 0) -> dict:
    thrash = np.zeros(int(cold_mb * 2**17)) if cold_mb else None
    sc = scenario(N, rounds * per_round + 10, False)
    keys, loop = Keys("bench", N), asyncio.get_running_loop()
    p = lockstep_player(_Node(keys, loop), sc, True)
    p.declare()
    p.finished, p.running = loop.create_future(), True
    p.publish(0)
    key = keys.inbox(1)
    bundles = [wire.Bundle.assemble("bench", 1, k, [estimate(N, j, k) for j in p.senders], [])
               for k in range(rounds * per_round)]
    player = [_timed(p._on_bundle, [(key, b) for b in bundles[r * per_round:(r + 1) * per_round]], thrash)
              for r in range(rounds)]
    assert p.k == rounds * per_round and p.node.rejected.total == 0
    jam = Jammer(_Node(keys, loop), sc, "carrier")
    jam.declare()
    jam.backlog = None
    msgs = [(keys.out(j), estimate(N, j, k)) for k in range(rounds * per_round) for j in range(1, N + 1)]
    # a step's N estimates arrive in one burst, drained back to back: one cold start per step
    steps = [msgs[k * N:(k + 1) * N] for k in range(rounds * per_round)]

    def jammer_step(burst):
        for kk, b in burst:
            jam.on_estimate(kk, b)
    jammer = [_timed(jammer_step, [(s,) for s in steps[r * per_round:(r + 1) * per_round]], thrash)
              for r in range(rounds)]
    assert jam.messages == len(msgs)
    # with no jammer: a step's estimates from each in-neighbour on out/<j>, one callback each
    d = lockstep_player(_Node(keys, loop), sc, False)
    d.declare()
    d.finished, d.running = loop.create_future(), True
    d.publish(0)
    handlers = {j: d._make_handler(j) for j in d.senders}
    direct_steps = [[(handlers[j], keys.out(j), estimate(N, j, k)) for j in d.senders] for k in range(rounds * per_round)]

    def direct_step(burst):
        for h, kk, b in burst:
            h(kk, b)
    direct = [_timed(direct_step, [(s,) for s in direct_steps[r * per_round:(r + 1) * per_round]], thrash)
              for r in range(rounds)]
    assert d.k == rounds * per_round and d.node.rejected.total == 0
    strict = lambda b: wire.safe_decode(b, None, run="bench", key=key, n=N, players=N)  # noqa: E731
    anchor = min(_timed(strict, [(b,) for b in bundles[r * per_round:(r + 1) * per_round]], thrash)
                 for r in range(rounds))
    return {"player_us": min(player), "jammer_us": min(jammer), "direct_player_us": min(direct),
            "direct_in_edges": len(d.senders), "strict_bundle_decode_us": anchor}


def main():
    ap = parser(__doc__, players=5, rounds=7)
    ap.add_argument("--cold", type=float, default=0, metavar="MB", help="evict the caches before each call")
    a = ap.parse_args()
    r = asyncio.run(measure(a.players, a.rounds, cold_mb=a.cold))
    print(f"N = {a.players}, {'cold (%g MB), ' % a.cold if a.cold else ''}best of {a.rounds}: player step {r['player_us']:.1f} us, jammer step "
          f"({a.players} estimates) {r['jammer_us']:.1f} us, player step with no jammer "
          f"({r['direct_in_edges']} estimates) {r['direct_player_us']:.1f} us; anchor, the strict decode of one "
          f"bundle: {r['strict_bundle_decode_us']:.1f} us (ratios {r['player_us'] / r['strict_bundle_decode_us']:.2f}, "
          f"{r['jammer_us'] / r['strict_bundle_decode_us']:.2f}, {r['direct_player_us'] / r['strict_bundle_decode_us']:.2f})")


if __name__ == "__main__":
    main()
