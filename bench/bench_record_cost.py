"""What recording costs a lockstep run's step rate, per MCAP encoding, in interleaved rounds.

Each round runs the same N-player attack scenario three times, one after the other: without
the recorder, with it writing JSON (the default since issue 22), with it writing msgpack (the
format before; NASHNET_RECORD_ENCODING=msgpack). Rates are the slowest player's; ratios are to
the no-recorder run of the same round, so the load of other work on the machine cancels out
as far as it is steady over a round.

    python bench/bench_record_cost.py [--players 5] [--steps 3000] [--rounds 4] [--json]
    python bench/bench_record_cost.py --writer     # the recorder's writer alone, CPU per step and way

The step rate on a shared machine swings more between runs than recording costs; ``--writer``
measures what the recorder's writer thread spends on the jammer's taps of a lockstep run at N
players (N estimates and N bundles a step, 200 to a tap), process CPU time, in-process, each
way: ``spool`` (the default: each tap checked, counted and written whole while the run is on),
``json at close`` (the JSON record made from that spool when the run is over), ``json``
(JSON as the taps arrive, NASHNET_RECORD_JSON_AT=live) and ``msgpack`` (every message written
in the wire's bytes).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_floor import nashnet_rate  # noqa: E402


def with_encoding(enc: str | None, fn):
    old = os.environ.get("NASHNET_RECORD_ENCODING")
    if enc is None:
        os.environ.pop("NASHNET_RECORD_ENCODING", None)
    else:
        os.environ["NASHNET_RECORD_ENCODING"] = enc
    try:
        return fn()
    finally:
        if old is None:
            os.environ.pop("NASHNET_RECORD_ENCODING", None)
        else:
            os.environ["NASHNET_RECORD_ENCODING"] = old


def with_env(kv: str | None, fn):
    if kv is None:
        return fn()
    k, v = kv.split("=", 1)
    old = os.environ.get(k)
    os.environ[k] = v
    try:
        return fn()
    finally:
        if old is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = old


def writer_cpu(N: int, steps: int, rounds: int) -> dict:
    import time

    import numpy as np

    from nashnet.core import wire
    from nashnet.recorder import mcap_log as ml, transcode as tc

    run, prefix = "b1", "nashnet/b1"
    edges = [(i % N + 1, i) for i in range(1, N + 1)] + [(1, 2)]  # a cycle and one more edge
    rng = np.random.default_rng(1)
    items, t = [], time.time_ns()
    for k in range(steps):
        ests = {}
        for j in range(1, N + 1):
            ests[j] = e = wire.Estimate(run, j, k, k * 0.01, rng.standard_normal(N), np.zeros(N, np.int8),
                                        np.zeros(N, np.int8), stamp=t).encode()
            items.append((f"{prefix}/out/{j}", e, t))
            t += 1000
        for i in range(1, N + 1):
            b = wire.Bundle.assemble(run, i, k, [ests[j] for a, j in edges if a == i], [], stamp=t)
            items.append((f"{prefix}/in/{i}", b, t))
            t += 1000
    # the jammer's taps of those messages, 200 items each, as the recorder receives them
    from nashnet.core.keys import Keys
    from nashnet.recorder.export import convert
    from nashnet.recorder.process import _Writer

    keys = Keys(run)
    taps = [wire.Tap.pack(run, n, [[key[len(prefix) + 1:], t_, data] for key, data, t_ in items[i:i + 200]])
            for n, i in enumerate(range(0, len(items), 200))]
    out = {}
    tmp = tempfile.mkdtemp(prefix="nashnet-bench-")
    # json: JSON as taps arrive (NASHNET_RECORD_JSON_AT=live); msgpack: the wire's bytes, each
    # message written; spool (the default): each tap checked, its items counted, written whole;
    # "json at close": what making the JSON record from that spool costs, after the run
    for rnd in range(rounds):
        for name, enc, spool in (("msgpack", "msgpack", False), ("json", "json", False), ("spool", "msgpack", True)):
            tc._EST_CACHE.clear()
            path = os.path.join(tmp, f"w-{name}.mcap")
            with ml.McapLogWriter(path, encoding=enc) as w:
                wt = _Writer(w, {}, None, None, None, 0.3, keys=keys, tap=True, spool=spool)
                c0 = time.process_time()
                for n, tap in enumerate(taps):
                    wt._unpack_tap(keys.tap(), tap, t + n, [])
                cpu = time.process_time() - c0
                counts = wt.counts()
            out.setdefault(name, []).append(round(cpu / steps * 1e6, 1))
            print(f"round {rnd + 1} writer {name:<14} {cpu / steps * 1e6:6.1f} us CPU a step "
                  f"({cpu / len(items) * 1e6:.2f} us a message)", flush=True)
            if spool:
                tc._EST_CACHE.clear()
                c0 = time.process_time()
                _, jw, _ = convert(path, os.path.join(tmp, "w-record.mcap"), "json")
                cpu = time.process_time() - c0
                assert jw.counts == counts and sum(counts.values()) == len(items)
                out.setdefault("json at close", []).append(round(cpu / steps * 1e6, 1))
                print(f"round {rnd + 1} writer {'json at close':<14} {cpu / steps * 1e6:6.1f} us CPU a step "
                      f"({cpu / len(items) * 1e6:.2f} us a message), after the run", flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--players", type=int, default=5)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--writer", action="store_true", help="only the MCAP writer, in-process, per encoding")
    ap.add_argument("--ab-env", action="append", default=[], metavar="KEY=VALUE",
                    help="one more JSON variant with this environment variable set (repeatable), e.g. "
                         "NASHNET_RECORD_PRIORITY=idle")
    a = ap.parse_args()
    if a.writer:
        res = writer_cpu(a.players, a.steps, a.rounds)
        for enc, v in res.items():
            print(f"writer {enc:<8} us CPU a step: {' / '.join(map(str, v))} (median {statistics.median(v)})")
        if a.json:
            print(json.dumps({"N": a.players, "steps": a.steps, "writer_us_per_step": res}))
        return
    out = tempfile.mkdtemp(prefix="nashnet-bench-")
    N, steps = a.players, a.steps
    variants = [("no recorder", None, False), ("MCAP json", "json", True), ("MCAP msgpack", "msgpack", True)]
    for kv in a.ab_env:  # one more JSON variant each, with this variable set
        variants.append((f"MCAP json {kv}"[:40], ("json", kv), True))
    rows: dict[str, list[float]] = {v[0]: [] for v in variants}
    for rnd in range(a.rounds):
        for name, enc, record in variants:
            kv = None
            if isinstance(enc, tuple):
                enc, kv = enc
            r = with_encoding(enc, lambda: with_env(kv, lambda: nashnet_rate(N, steps, True, record, out)))
            rows[name].append(r["steps_per_s"])
            print(f"round {rnd + 1} N={N} {name:<13} {r['steps_per_s']:>7.0f} steps/s", flush=True)
    base = rows["no recorder"]
    summary = {}
    for name, rates in rows.items():
        ratios = [x / b for x, b in zip(rates, base)]
        summary[name] = {"steps_per_s": [round(x) for x in rates], "ratio": [round(x, 2) for x in ratios],
                         "median_ratio": round(statistics.median(ratios), 2)}
        print(f"{name:<13} {' / '.join(str(round(x)) for x in rates):>28} steps/s   x no recorder "
              f"{' / '.join(f'{x:.2f}' for x in ratios)} (median {statistics.median(ratios):.2f})")
    if a.json:
        print(json.dumps({"N": N, "steps": steps, **summary}))


if __name__ == "__main__":
    main()
