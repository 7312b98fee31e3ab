"""The lockstep hot path warm, in one process, with no Zenoh: a player's step (one bundle of its
in-neighbours' estimates in, its next estimate out) and the jammer's step (N estimates in, the
bundles out), against the strict decode of one bundle measured in the same run as the anchor.

    python bench/bench_hotpath.py [--players 5] [--rounds 7]

Warm numbers understate what a step costs in a run, where six processes share two cores and
their caches (README, "Where a step goes"); compare them as ratios to the anchor.
"""
import argparse
import asyncio
import os
import sys
import time
import timeit

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_lockstep import scenario  # noqa: E402
from nashnet.attacker.jammer import Jammer  # noqa: E402
from nashnet.agents.player import Player  # noqa: E402
from nashnet.core import wire  # noqa: E402
from nashnet.core.keys import Keys  # noqa: E402


class _Pub:
    count = 0

    def put(self, data: bytes) -> None:
        self.count += 1


class _Node:
    """What Player and Jammer use of a Node, minus Zenoh: puts are counted and dropped."""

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


async def measure(N: int, rounds: int, per_round: int = 2000) -> dict:
    sc = scenario(N, rounds * per_round + 10, False)
    keys, loop = Keys("bench", N), asyncio.get_running_loop()
    p = Player(_Node(keys, loop), sc, 1, "lockstep", "carrier", True, 0.1, 100, 0.1)
    p.declare()
    p.finished, p.running = loop.create_future(), True
    p.publish(0)
    key = keys.inbox(1)
    bundles = [wire.Bundle.assemble("bench", 1, k, [estimate(N, j, k) for j in p.senders], [])
               for k in range(rounds * per_round)]
    player = []
    for r in range(rounds):
        t = time.perf_counter()
        for b in bundles[r * per_round:(r + 1) * per_round]:
            p._on_bundle(key, b)
        player.append((time.perf_counter() - t) / per_round * 1e6)
    assert p.k == rounds * per_round and p.node.rejected.total == 0
    jam = Jammer(_Node(keys, loop), sc, "carrier")
    jam.declare()
    jam.backlog = None
    msgs = [(keys.out(j), estimate(N, j, k)) for k in range(rounds * per_round) for j in range(1, N + 1)]
    jammer = []
    for r in range(rounds):
        t = time.perf_counter()
        for kk, b in msgs[r * per_round * N:(r + 1) * per_round * N]:
            jam.on_estimate(kk, b)
        jammer.append((time.perf_counter() - t) / per_round * 1e6)
    assert jam.messages == len(msgs)
    anchor = min(timeit.repeat(lambda: wire.safe_decode(bundles[0], None, run="bench", key=key, n=N, players=N),
                               number=per_round, repeat=rounds)) / per_round * 1e6
    return {"player_us": min(player), "jammer_us": min(jammer), "strict_bundle_decode_us": anchor}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--players", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=7)
    a = ap.parse_args()
    r = asyncio.run(measure(a.players, a.rounds))
    print(f"N = {a.players}, best of {a.rounds}: player step {r['player_us']:.1f} us, jammer step "
          f"({a.players} estimates) {r['jammer_us']:.1f} us; anchor, the strict decode of one bundle: "
          f"{r['strict_bundle_decode_us']:.1f} us (ratios {r['player_us'] / r['strict_bundle_decode_us']:.2f}, "
          f"{r['jammer_us'] / r['strict_bundle_decode_us']:.2f})")


if __name__ == "__main__":
    main()
