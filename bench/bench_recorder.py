"""Recorder throughput over Zenoh, and what live Rerun streaming costs.

A publisher process (``python -m nashnet.recorder.synthetic --kind steady``, messages encoded
before the clock starts) sends protocol-exact ``est`` messages on ``out/1..5`` to a recorder
process (``python -m nashnet.recorder.process``) over Zenoh peers on 127.0.0.1, as fast as it
can (BLOCK congestion control, so nothing is dropped on the way) or at a fixed rate, then a
report from each player. Reported per run: messages sent / recorded / lost, the publisher's
rate, the recorder's receive rate (first to last receive time in the MCAP), the recorder's CPU
seconds per message (from wait4's rusage) and so its capacity per core, and its largest
backlog. Then the same with ``--rerun save FILE.rrd`` (live streaming on) to measure its cost,
and the writer alone (McapLogWriter in-process).

    /work/venv/bin/python bench/bench_recorder.py [--count 300000] [--paced 20000] [--json]

The numbers depend on what else runs on the machine (2 cores here, shared by both processes).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

from _common import parser

PY = sys.executable


def run_once(tmp: str, count: int, *, live: bool = False, rate: float | None = None, express: bool = True,
             env: dict | None = None, tag: str = "", baseline_cpu: float | None = None) -> dict:
    from nashnet.recorder import mcap_log as ml
    from nashnet.recorder.process import recorder_argv
    from nashnet.runtime.zconf import free_ports, loopback_endpoint, wait_port

    run = f"bench{tag}"
    (port,) = free_ports(1)
    out = os.path.join(tmp, f"{run}.mcap")
    rrd = os.path.join(tmp, f"{run}.rrd")
    players = 5
    argv = recorder_argv(run, out, [f"player/{i}" for i in range(1, players + 1)], listen=[loopback_endpoint(port)],
                         rerun=("save", rrd) if live else ("none",), timeout=300,
                         extra=["--no-multicast-scouting", "--json"])
    rec = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    wait_port(port, timeout=20)
    pub_argv = [PY, "-m", "nashnet.recorder.synthetic", "--run", run, "--kind", "steady", "--count", str(count),
                "--players", str(players), "--reports", "--prebuild", "--wait", "120",
                "-e", loopback_endpoint(port), "-l", "tcp/127.0.0.1:0", "--no-multicast-scouting"]
    if rate:
        pub_argv += ["--rate", str(rate)]
    if not express:
        pub_argv.append("--no-express")
    pub = subprocess.run(pub_argv, capture_output=True, text=True, timeout=600, env=env)
    _, status, ru = os.wait4(rec.pid, 0)
    rec.returncode = os.waitstatus_to_exitcode(status)
    rec_out = rec.stdout.read()
    rec_err = rec.stderr.read()
    if pub.returncode != 0 or rec.returncode not in (0, 1):
        raise RuntimeError(f"publisher rc={pub.returncode} {pub.stderr[-2000:]}\nrecorder rc={rec.returncode} {rec_err[-2000:]}")
    p = json.loads(pub.stdout)
    r = json.loads(rec_out)
    sent = p["sent"]
    got = r["counts"]
    lost = sum(n - got.get(k, 0) for k, n in sent.items())
    # receive rate over the data messages, from the MCAP's own log times
    first = last = None
    n_out = 0
    for m in ml.read_log(out).messages:
        if "/out/" in m.topic:
            n_out += 1
            first = m.log_time if first is None else first
            last = m.log_time
    span = (last - first) / 1e9 if first is not None and last > first else float("nan")
    cpu = ru.ru_utime + ru.ru_stime - (baseline_cpu or 0.0)
    res = {
        "live": live,
        "express": express,
        "paced_rate": rate,
        "sent": p["total"],
        "recorded": sum(got.values()) - 1,  # minus the recorder's own report
        "lost": lost,
        "publisher_rate": round(p["rate"]),
        "recorder_rate": round(n_out / span) if span == span else None,
        "recorder_cpu_s": round(cpu, 2),  # minus the start-up/shut-down baseline
        "recorder_cpu_total_s": round(ru.ru_utime + ru.ru_stime, 2),
        "recorder_cpu_us_per_msg": round(1e6 * cpu / max(1, p["total"]), 2),
        "capacity_per_core": round(p["total"] / cpu) if cpu else None,
        "max_backlog": r["max_backlog"],
        "mcap_bytes": r["file_size"],
        "recorder_wall_s": round(r["seconds"], 2),
    }
    if live:
        res["live_stats"] = r.get("live")
        res["rrd_bytes"] = os.path.getsize(rrd) if os.path.exists(rrd) else None
    return res


def writer_alone(tmp: str, n: int = 200_000) -> dict:
    import numpy as np

    from nashnet.core import wire
    from nashnet.core.keys import Keys
    from nashnet.recorder.mcap_log import McapLogWriter

    keys = Keys("w")
    z = np.zeros(5, np.int8)
    msgs = [(keys.out(1 + i % 5), wire.Estimate("w", 1 + i % 5, i // 5, i * 0.01, np.arange(5.0) + i, z, z).encode())
            for i in range(n)]
    path = os.path.join(tmp, "writer.mcap")
    out = {"messages": n}
    # one message at a time (write, as the direct feed does), and in batches of 200 (write_many, as
    # a jammer's tap of ~20 lockstep steps arrives), interleaved twice
    for rnd in range(2):
        for how in ("write", "write_many"):
            t0 = time.perf_counter()
            with McapLogWriter(path) as w:
                now = time.time_ns
                if how == "write":
                    for k, d in msgs:
                        w.write(k, d, now())
                else:
                    for lo in range(0, n, 200):
                        t = now()
                        w.write_many([(k, d, t) for k, d in msgs[lo:lo + 200]])
            dt = time.perf_counter() - t0
            out.setdefault(how, []).append({"seconds": round(dt, 3), "msgs_per_s": round(n / dt)})
    out["bytes"] = os.path.getsize(path)
    return out


def main() -> int:
    ap = parser(__doc__, json=True)
    ap.add_argument("--count", type=int, default=300_000, help="messages per full-speed run")
    ap.add_argument("--paced", type=float, default=20_000, help="rate of the paced runs (msg/s); 0 to skip")
    ap.add_argument("--paced-count", type=int, default=100_000)
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory()
    home = os.path.join(tmp.name, "home")
    os.makedirs(home)
    env = dict(os.environ, HOME=home, XDG_CONFIG_HOME=os.path.join(home, ".config"),
               XDG_DATA_HOME=os.path.join(home, ".local/share"), XDG_CACHE_HOME=os.path.join(home, ".cache"))
    subprocess.run([os.path.join(os.path.dirname(PY), "rerun"), "analytics", "disable"], env=env,
                   capture_output=True, timeout=60, start_new_session=True)
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = None
    results = {"load_before": load, "writer_alone": writer_alone(tmp.name)}
    # CPU of a recorder that starts, records 5 messages and stops: subtracted from the runs below
    base = run_once(tmp.name, 5, env=env, tag="z0")
    base_live = run_once(tmp.name, 5, env=env, tag="z1", live=True)
    b0, b1 = base["recorder_cpu_total_s"], base_live["recorder_cpu_total_s"]
    results["baseline_cpu_s"] = {"plain": b0, "live": b1}
    runs = []
    runs.append(("full speed, express", run_once(tmp.name, args.count, env=env, tag="a", baseline_cpu=b0)))
    runs.append(("full speed, batched (no express)", run_once(tmp.name, args.count, express=False, env=env, tag="b",
                                                              baseline_cpu=b0)))
    runs.append(("full speed, batched, live Rerun (save)", run_once(tmp.name, args.count, express=False, live=True, env=env,
                                                                    tag="c", baseline_cpu=b1)))
    if args.paced:
        runs.append((f"paced {args.paced:g}/s", run_once(tmp.name, args.paced_count, rate=args.paced, env=env, tag="d",
                                                         baseline_cpu=b0)))
        runs.append((f"paced {args.paced:g}/s, live Rerun (save)",
                     run_once(tmp.name, args.paced_count, rate=args.paced, live=True, env=env, tag="e", baseline_cpu=b1)))
    results["runs"] = {name: r for name, r in runs}
    if args.json:
        print(json.dumps(results))
        return 0
    w = results["writer_alone"]
    print(f"load average before: {load}; recorder start-up+shut-down CPU {b0} s (live: {b1} s), subtracted below")
    for how in ("write", "write_many"):
        print(f"McapLogWriter alone, {how}: " + " / ".join(f"{r['msgs_per_s']:,}" for r in w[how])
              + f" msg/s ({w['messages']:,} messages)")
    for name, r in runs:
        print(f"{name}:")
        print(f"  sent {r['sent']:,}, recorded {r['recorded']:,}, lost {r['lost']}; publisher {r['publisher_rate']:,} msg/s, "
              f"recorder received {r['recorder_rate']:,} msg/s; max backlog {r['max_backlog']:,}")
        print(f"  recorder CPU {r['recorder_cpu_s']} s = {r['recorder_cpu_us_per_msg']} us/msg "
              f"(capacity ~{r['capacity_per_core']:,} msg/s per core)")
        if r["live"]:
            ls = r.get("live_stats") or {}
            print(f"  live: {ls.get('messages')} messages to Rerun in {ls.get('batches')} batches, busy {ls.get('busy_s')} s, "
                  f"dropped {ls.get('dropped')}, .rrd {r.get('rrd_bytes')} bytes, error {ls.get('error')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
