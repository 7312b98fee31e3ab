"""How a nashnet process is run (nashnet.runtime.tuning), checked in real subprocesses: the
scheduling policy of every thread, Zenoh's among them, and the Zenoh runtime variable."""
import json
import os
import subprocess
import sys

import pytest

PROBE = r"""
import json, os, sys
from nashnet.runtime import tuning, zconf
tuning.before_session(sys.argv[1] if sys.argv[1] != "none" else None)
import threading, zenoh
port = zconf.free_ports(1)[0]
a = zenoh.open(zconf.loopback_config(port))
b = zenoh.open(zconf.loopback_config(None, [port]))
got = threading.Event()
sub = a.declare_subscriber("tuning/probe", lambda sample: got.set())
for _ in range(100):  # a link and a delivery: Zenoh's TX and RX threads are up
    b.put("tuning/probe", b"x")
    if got.wait(0.1):
        break
pols = {}
for t in os.listdir("/proc/self/task"):
    with open(f"/proc/self/task/{t}/comm") as f:
        pols[f.read().strip() + "/" + t] = os.sched_getscheduler(int(t))
pols["main"] = os.sched_getscheduler(0)
b.close(); a.close()
print(json.dumps({"policies": pols, "runtime": os.environ.get("ZENOH_RUNTIME"), "delivered": got.is_set()}))
"""


def probe(mode: str, **env) -> dict:
    e = {k: v for k, v in os.environ.items() if k not in ("ZENOH_RUNTIME", "NASHNET_SCHED")}
    e.update(env)
    out = subprocess.run([sys.executable, "-c", PROBE, mode], env=e, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not hasattr(os, "SCHED_BATCH"), reason="no SCHED_BATCH on this OS")
def test_lockstep_process_and_its_zenoh_threads_run_batch_with_one_rx_thread():
    d = probe("lockstep")
    assert d["delivered"] and d["runtime"] == "(rx: (worker_threads: 1))"
    zenoh_threads = {n: p for n, p in d["policies"].items() if n.startswith(("rx-", "tx-", "net-", "acc-", "app-"))}
    assert any(n.startswith("rx-") for n in zenoh_threads), d["policies"]
    # every thread started after the policy was set runs under it (numpy's, started at import, may not)
    assert set(zenoh_threads.values()) == {os.SCHED_BATCH} and d["policies"]["main"] == os.SCHED_BATCH, d["policies"]
    assert not any(n.startswith("rx-1") for n in zenoh_threads), zenoh_threads  # one RX thread


def test_realtime_and_opt_out_keep_the_default_policy_and_a_users_runtime_is_kept():
    assert set(probe("realtime")["policies"].values()) == {os.SCHED_OTHER}
    d = probe("lockstep", NASHNET_SCHED="normal", ZENOH_RUNTIME="(rx: (worker_threads: 2))")
    assert set(d["policies"].values()) == {os.SCHED_OTHER}
    assert d["runtime"] == "(rx: (worker_threads: 2))"
    assert any(n.startswith("rx-1") for n in d["policies"]), d["policies"]  # Zenoh took the user's two
    assert probe("none", ZENOH_RUNTIME="")["runtime"] == "(rx: (worker_threads: 1))"  # empty hangs Zenoh: replaced
