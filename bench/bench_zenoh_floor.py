"""The latency/throughput floor Zenoh sets on this machine, for nashnet-sized messages.

Measures, with every endpoint an asyncio process (nashnet.runtime.barrier.AsyncSubscriber
and BLOCK publishers, peers on 127.0.0.1):

* direct: this process publishes an Estimate (of a 5-player run) -> an echo process
  republishes it -> this process. Round trip = 2 hops.
* relay:  this process -> relay process -> echo process -> relay -> this process, the
  relay republishing like the jammer does. Round trip = 4 hops.

for each with ``express`` on and off, as ping-pong round trips (median / p90 / p99 and
round trips/s) and as a pipelined stream (messages/s: all sent back to back, each echoed).
Also the in-process cost of encoding/decoding the Estimate.

    /work/venv/bin/python bench/bench_zenoh_floor.py [--rounds 2000] [--stream 10000] [--json]

Importable: ``measure_floor(...) -> dict`` (see its docstring for the keys).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import subprocess
import sys
import time
import timeit
from importlib import metadata

from _common import parser
import numpy as np
import zenoh

from nashnet.core import wire
from nashnet.core.keys import Keys, new_run_id
from nashnet.runtime.door import (EXPRESS_DEFAULT, AsyncSubscriber, declare_alive,
                                     declare_block_publisher, wait_for_roles, wait_matching)
from nashnet.runtime.zconf import free_ports, loopback_config

ECHO_ROLE = "player/1"  # reuse protocol roles for the liveliness barrier
RELAY_ROLE = "jammer"


def _bk(run: str, name: str) -> str:
    return f"nashnet-bench/{run}/{name}"


def _estimate_bytes(n: int, k: int = 0, run: str = "bench") -> bytes:
    rng = np.random.default_rng(k)
    return wire.Estimate(run, 1, k, k * 0.01, rng.standard_normal(n), np.zeros(n, np.int8),
                         np.zeros(n, np.int8)).encode()


# ----------------------------------------------------------------- child processes
async def _child(role: str, run: str, seed_port: int, express: bool) -> None:
    session = zenoh.open(loopback_config(None, [seed_port]))
    keys = Keys(run)
    routes = {  # subscribe key -> publish key
        "echo": {"d/ping": "d/pong", "r/r2b": "r/b2r"},
        "relay": {"r/a2r": "r/r2b", "r/b2r": "r/r2a"},
    }[role]
    stop = asyncio.Event()
    subs, pubs = [], []
    for src, dst in routes.items():
        pub = declare_block_publisher(session, _bk(run, dst), express=express)
        pubs.append(pub)
        put = pub.put
        subs.append(AsyncSubscriber(session, _bk(run, src), lambda key, payload, put=put: put(payload)))
    subs.append(AsyncSubscriber(session, _bk(run, "stop"), lambda key, payload: stop.set()))
    for pub in pubs:
        await wait_matching(pub, 20.0)
    token = declare_alive(session, keys, ECHO_ROLE if role == "echo" else RELAY_ROLE)
    try:
        await asyncio.wait_for(stop.wait(), 120.0)
    finally:
        token.undeclare()
        for s in subs:
            s.close()
        session.close()


# ----------------------------------------------------------------- measuring side
async def _pingpong(pub: zenoh.Publisher, sub: AsyncSubscriber, msgs: list[bytes], warmup: int) -> list[float]:
    put, get = pub.put, sub.get
    rtts: list[float] = []
    clock = time.perf_counter_ns
    for i, m in enumerate(msgs):
        t0 = clock()
        put(m)
        await get()
        if i >= warmup:
            rtts.append((clock() - t0) / 1000.0)
    return rtts


async def _stream(pub: zenoh.Publisher, sub: AsyncSubscriber, msg: bytes, count: int, timeout: float) -> float:
    put, q = pub.put, sub.queue
    t0 = time.perf_counter()
    for _ in range(count):
        put(msg)
    got = 0
    deadline = time.monotonic() + timeout
    while got < count:
        await asyncio.wait_for(q.get(), max(0.01, deadline - time.monotonic()))
        got += 1
    return count / (time.perf_counter() - t0)


def _stats(rtts: list[float], hops: int) -> dict:
    rtts_sorted = sorted(rtts)
    med = statistics.median(rtts_sorted)
    mean = statistics.fmean(rtts_sorted)
    return {
        "rtt_us_median": round(med, 1),
        "rtt_us_p90": round(rtts_sorted[int(0.90 * (len(rtts_sorted) - 1))], 1),
        "rtt_us_p99": round(rtts_sorted[int(0.99 * (len(rtts_sorted) - 1))], 1),
        "rtt_us_mean": round(mean, 1),
        "one_way_us": round(med / 2, 1),
        "us_per_hop": round(med / hops, 1),
        "roundtrips_per_s": round(1e6 / mean),
    }


async def _measure_one(express: bool, n_players: int, rounds: int, warmup: int, stream: int,
                       timeout: float) -> dict:
    run = new_run_id()
    keys = Keys(run)
    (port,) = free_ports(1)
    session = zenoh.open(loopback_config(port, []))
    procs: list[subprocess.Popen] = []
    subs: list[AsyncSubscriber] = []
    try:
        d_pong = AsyncSubscriber(session, _bk(run, "d/pong"))
        r_pong = AsyncSubscriber(session, _bk(run, "r/r2a"))
        subs += [d_pong, r_pong]
        d_ping = declare_block_publisher(session, _bk(run, "d/ping"), express=express)
        r_ping = declare_block_publisher(session, _bk(run, "r/a2r"), express=express)
        stop = declare_block_publisher(session, _bk(run, "stop"))
        for role in ("echo", "relay"):
            procs.append(subprocess.Popen(
                [sys.executable, os.path.abspath(__file__), "--child", role, "--run", run,
                 "--seed-port", str(port), "--child-express", "1" if express else "0"]))
        await wait_for_roles(session, keys, [ECHO_ROLE, RELAY_ROLE], timeout)
        await wait_matching(d_ping, timeout)
        await wait_matching(r_ping, timeout)
        msgs = [_estimate_bytes(n_players, k, run) for k in range(warmup + rounds)]
        out = {}
        for name, pub, sub, hops in (("direct", d_ping, d_pong, 2), ("relay", r_ping, r_pong, 4)):
            rtts = await _pingpong(pub, sub, msgs, warmup)
            res = _stats(rtts, hops)
            if stream:
                res["stream_msgs_per_s"] = round(await _stream(pub, sub, msgs[0], stream, timeout))
            out[name] = res
        stop.put(b"stop")
        return out
    finally:
        for p in procs:
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for s in subs:
            s.close()
        session.close()


def _wire_costs(n: int) -> dict:
    e = wire.Estimate("20250101-120000-abcdef", 2, 12345, 123.45, np.arange(float(n)),
                      np.zeros(n, np.int8), np.zeros(n, np.int8))
    b = e.encode()
    key = Keys(e.run).out(2)  # where an est arrives (in/<i> carries bundles)

    def t(f, number=20000):
        return min(timeit.repeat(f, number=number, repeat=5)) / number * 1e6

    return {
        "message_bytes": len(b),
        "encode_us": round(t(e.encode), 2),
        "decode_us": round(t(lambda: wire.decode(b)), 2),
        "decode_checked_us": round(t(lambda: wire.decode(b, run=e.run, key=key, n=n, players=n)), 2),
    }


def measure_floor(n_players: int = 5, rounds: int = 2000, warmup: int = 200, stream: int = 10000,
                  express: tuple[bool, ...] = (EXPRESS_DEFAULT, not EXPRESS_DEFAULT),
                  timeout: float = 30.0) -> dict:
    """Measure the Zenoh floor; returns a JSON-ready dict.

    ``result["express_on"|"express_off"]["direct"|"relay"]`` holds ``rtt_us_median``,
    ``rtt_us_p90``, ``rtt_us_p99``, ``rtt_us_mean``, ``one_way_us`` (median RTT / 2),
    ``us_per_hop``, ``roundtrips_per_s`` and ``stream_msgs_per_s``; ``result["wire"]`` the
    Estimate's size and encode/decode cost; ``result["floor"]`` the headline numbers for the
    first setting of ``express`` (by default nashnet's own, EXPRESS_DEFAULT = off):
    ``direct_one_way_us``, ``direct_rtt_us``, ``relay_one_way_us``, ``relay_rtt_us``,
    ``direct_msgs_per_s``, ``relay_msgs_per_s``, ``steps_per_s_ceiling``. A lockstep step needs at
    least one relay path (player -> jammer -> player), so ``relay_one_way_us`` is the floor
    of a step's duration and ``1e6 / relay_one_way_us`` the ceiling on steps/s.
    """
    result: dict = {
        "n_players": n_players,
        "rounds": rounds,
        "stream": stream,
        "zenoh": metadata.version("eclipse-zenoh"),
        "python": sys.version.split()[0],
        "cpus": os.cpu_count(),
        "wire": _wire_costs(n_players),
    }
    for ex in express:
        result["express_on" if ex else "express_off"] = asyncio.run(
            _measure_one(ex, n_players, rounds, warmup, stream, timeout))
    head = result["express_on" if express[0] else "express_off"]
    result["floor"] = {
        "express": bool(express[0]),
        "direct_one_way_us": head["direct"]["one_way_us"],
        "direct_rtt_us": head["direct"]["rtt_us_median"],
        "relay_one_way_us": head["relay"]["one_way_us"],
        "relay_rtt_us": head["relay"]["rtt_us_median"],
        "direct_msgs_per_s": head["direct"].get("stream_msgs_per_s"),
        "relay_msgs_per_s": head["relay"].get("stream_msgs_per_s"),
        "steps_per_s_ceiling": round(1e6 / head["relay"]["one_way_us"]),
    }
    return result


def format_floor(r: dict) -> str:
    w = r["wire"]
    lines = [
        f"zenoh {r['zenoh']}, python {r['python']}, {r['cpus']} cpus; Estimate of a {r['n_players']}-player "
        f"run = {w['message_bytes']} B; encode {w['encode_us']} us, decode {w['decode_us']} us "
        f"(fully checked {w['decode_checked_us']} us)",
        f"{'setting':<12}{'path':<8}{'rtt med':>9}{'p90':>8}{'p99':>8}{'one-way':>9}{'us/hop':>8}"
        f"{'rt/s':>8}{'stream msg/s':>14}",
    ]
    for name in ("express_off", "express_on"):
        if name not in r:
            continue
        for path in ("direct", "relay"):
            s = r[name][path]
            lines.append(f"{name:<12}{path:<8}{s['rtt_us_median']:>9}{s['rtt_us_p90']:>8}{s['rtt_us_p99']:>8}"
                         f"{s['one_way_us']:>9}{s['us_per_hop']:>8}{s['roundtrips_per_s']:>8}"
                         f"{s.get('stream_msgs_per_s', '-'):>14}")
    f = r["floor"]
    lines.append(f"floor (express {'on' if f['express'] else 'off'}): one-way {f['direct_one_way_us']} us direct, "
                 f"{f['relay_one_way_us']} us through a relay process -> at most ~{f['steps_per_s_ceiling']} "
                 f"lockstep steps/s")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = parser(__doc__, players=5, rounds=2000, json=True, first_paragraph=True)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--stream", type=int, default=10000)
    ap.add_argument("--express", choices=["both", "on", "off"], default="both")
    ap.add_argument("--child", choices=["echo", "relay"], help=argparse.SUPPRESS)
    ap.add_argument("--run", help=argparse.SUPPRESS)
    ap.add_argument("--seed-port", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--child-express", choices=["0", "1"], default="0", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        asyncio.run(_child(args.child, args.run, args.seed_port, args.child_express == "1"))
        return
    express = {"both": (EXPRESS_DEFAULT, not EXPRESS_DEFAULT), "on": (True,), "off": (False,)}[args.express]
    r = measure_floor(args.players, args.rounds, args.warmup, args.stream, express)
    print(json.dumps(r) if args.json else format_floor(r))


if __name__ == "__main__":
    main()
