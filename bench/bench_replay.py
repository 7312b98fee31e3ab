"""Time to replay a 1,000,000-message MCAP log to a Rerun .rrd file.

The MCAP is generated here: a protocol-exact synthetic run (nashnet.recorder.synthetic) of
5 players on the paper's 6-edge digraph, with two attack intervals, long enough for the
requested number of messages. Rerun runs inside a temporary HOME with analytics disabled.

    /work/venv/bin/python bench/bench_replay.py [--messages 1000000] [--keep DIR] [--json]
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time


from _common import parser


def main() -> int:
    ap = parser(__doc__, json=True)
    ap.add_argument("--messages", type=int, default=1_000_000)
    ap.add_argument("--keep", metavar="DIR", help="write the files here and keep them")
    args = ap.parse_args()

    tmp = tempfile.TemporaryDirectory()
    home = os.path.join(tmp.name, "home")
    os.makedirs(home)
    for k, sub in (("HOME", ""), ("XDG_CONFIG_HOME", ".config"), ("XDG_DATA_HOME", ".local/share"), ("XDG_CACHE_HOME", ".cache")):
        os.environ[k] = os.path.join(home, sub) if sub else home
    rerun_bin = os.path.join(os.path.dirname(sys.executable), "rerun")
    subprocess.run([rerun_bin, "analytics", "disable"], capture_output=True, timeout=60, start_new_session=True)

    from nashnet.recorder import mcap_log as ml
    from nashnet.display.replay import replay
    from nashnet.recorder.synthetic import SyntheticRun, write_synthetic_mcap

    out_dir = args.keep or tmp.name
    os.makedirs(out_dir, exist_ok=True)
    mcap = os.path.join(out_dir, "bench_replay.mcap")
    rrd = os.path.join(out_dir, "bench_replay.rrd")
    per_step = 5 + 6  # est on out/1..5 and one message per edge on in/<i>/<j>
    steps = max(10, args.messages // per_step)
    h = 0.001
    run = SyntheticRun(steps=steps, h=h, rate=3.0 / (steps * h) * 5,
                       attacks=(((2, 1), steps // 5, steps // 5 + steps // 20), ((1, 5), steps // 2, steps // 2 + steps // 10)))
    t0 = time.perf_counter()
    _, counts = write_synthetic_mcap(mcap, run)
    t_gen = time.perf_counter() - t0
    n_msgs = sum(counts.values())
    size = os.path.getsize(mcap)

    t0 = time.perf_counter()
    log = ml.read_log(mcap)
    t_read = time.perf_counter() - t0
    del log

    t0 = time.perf_counter()
    res = replay(mcap, save=rrd)
    t_replay = time.perf_counter() - t0
    rrd_size = os.path.getsize(rrd)

    t0 = time.perf_counter()
    v = subprocess.run([rerun_bin, "rrd", "verify", rrd], capture_output=True, text=True, timeout=600,
                       start_new_session=True)
    t_verify = time.perf_counter() - t0

    out = {
        "messages": n_msgs,
        "steps": steps,
        "mcap_bytes": size,
        "generate_s": round(t_gen, 2),
        "read_s": round(t_read, 2),
        "read_msgs_per_s": round(n_msgs / t_read),
        "replay_to_rrd_s": round(t_replay, 2),
        "replay_msgs_per_s": round(n_msgs / t_replay),
        "rrd_bytes": rrd_size,
        "rrd_verify_ok": v.returncode == 0,
        "rrd_verify_s": round(t_verify, 2),
        "relative_error": res.runs[0].stats["relative_error"],
        "rejected": res.runs[0].stats["rejected"]["total"],
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(f"replay of {n_msgs:,} messages ({steps:,} steps, MCAP {size / 1e6:.1f} MB, generated in {t_gen:.1f} s)")
        print(f"  read MCAP only:       {t_read:6.2f} s  ({n_msgs / t_read:,.0f} msg/s)")
        print(f"  replay to .rrd total: {t_replay:6.2f} s  ({n_msgs / t_replay:,.0f} msg/s; read+decode+log+write)")
        print(f"  .rrd: {rrd_size / 1e6:.1f} MB, rerun rrd verify {'ok' if v.returncode == 0 else 'FAILED'} in {t_verify:.1f} s")
    return 0 if v.returncode == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
