"""How a nashnet process is run (nashnet.runtime.tuning), checked in real subprocesses: the
scheduling policy of every thread, Zenoh's among them, and the Zenoh runtime variable."""
import json
import os
import pathlib
import subprocess
import sys
import time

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


pytestmark = pytest.mark.net  # the whole file starts Zenoh peers / child processes


def probe(mode: str, **env) -> dict:
    e = {k: v for k, v in os.environ.items() if k not in ("ZENOH_RUNTIME", "NASHNET_SCHED")}
    e.update(env)
    out = subprocess.run([sys.executable, "-c", PROBE, mode], env=e, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not hasattr(os, "SCHED_BATCH"), reason="no SCHED_BATCH on this OS")
def test_lockstep_process_and_its_zenoh_threads_run_batch_with_one_rx_thread():
    from nashnet.runtime.tuning import ONE_RX_THREAD
    d = probe("lockstep")
    assert d["delivered"] and d["runtime"] == ONE_RX_THREAD
    zenoh_threads = {n: p for n, p in d["policies"].items() if n.startswith(("rx-", "tx-", "net-", "acc-", "app-"))}
    assert any(n.startswith("rx-") for n in zenoh_threads), d["policies"]
    # every thread started after the policy was set runs under it (numpy's, started at import, may not)
    assert set(zenoh_threads.values()) == {os.SCHED_BATCH} and d["policies"]["main"] == os.SCHED_BATCH, d["policies"]
    # One RX worker, and the acceptor's and the network's runtimes handed over to it: a link was
    # accepted and one connected, and no thread of theirs exists (rx-0 waits on the sockets
    # itself). An rx-1 may: tokio names its blocking pool's threads (a connect's address lookup)
    # as it names its workers, so the name cannot count the workers.
    assert not any(n.startswith(("acc-", "net-")) for n in zenoh_threads), zenoh_threads


def test_realtime_and_opt_out_keep_the_default_policy_and_a_users_runtime_is_kept():
    from nashnet.runtime.tuning import ONE_RX_THREAD
    assert set(probe("realtime")["policies"].values()) == {os.SCHED_OTHER}
    d = probe("lockstep", NASHNET_SCHED="normal", ZENOH_RUNTIME="(rx: (worker_threads: 2))")
    assert set(d["policies"].values()) == {os.SCHED_OTHER}
    assert d["runtime"] == "(rx: (worker_threads: 2))"
    assert any(n.startswith("rx-1") for n in d["policies"]), d["policies"]  # Zenoh took the user's two
    assert any(n.startswith(("acc-", "net-")) for n in d["policies"]), d["policies"]  # and no handover
    assert probe("none", ZENOH_RUNTIME="")["runtime"] == ONE_RX_THREAD  # empty hangs Zenoh: replaced


def test_launched_children_share_the_launchers_session_and_lead_their_own_groups(tmp_path):
    """A session of its own would put every child in an autogroup of its own where the kernel
    has autogroups on, and N + 2 of them sharing two cores made lockstep 1.11-1.13x slower; a
    process group of its own is what the launcher stops, grandchildren and all."""
    from nashnet.runtime.launcher import Children
    kids = Children(tmp_path)
    sleeper = [sys.executable, "-c", "import subprocess, sys, time; "
               "subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)']); print('up', flush=True); time.sleep(60)"]
    try:
        for role in ("player/1", "jammer"):
            kids.spawn(role, sleeper)
        for role, p in kids.procs.items():  # stdout is a file (a pipe nobody reads would block)
            deadline = time.monotonic() + 60
            while kids.output(role).strip() != "up":
                assert time.monotonic() < deadline and p.poll() is None, kids.tail(role)
                time.sleep(0.05)
            assert os.getpgid(p.pid) == p.pid, role  # its own group: what stop() signals
            assert os.getsid(p.pid) == os.getsid(0), role  # the launcher's session
            if _autogroup("self") is not None:  # one autogroup for the launcher and all its children
                assert _autogroup(p.pid) == _autogroup("self"), role
        grandchildren = [int(t) for p in kids.procs.values()
                         for t in pathlib.Path(f"/proc/{p.pid}/task/{p.pid}/children").read_text().split()]
        assert len(grandchildren) == 2
    finally:
        kids.stop(grace=0.5)
    assert all(p.poll() is not None for p in kids.procs.values())
    assert all(_gone(g) for g in grandchildren)  # the group's kill reached them too


def _autogroup(pid) -> str | None:
    """The scheduler autogroup pid runs in, or None where none applies: the kernel lacks them, or
    the task sits in a cgroup of its own (a container), where the file reads empty and the
    cgroup, not the session, is what shares the CPU."""
    try:
        fields = pathlib.Path(f"/proc/{pid}/autogroup").read_text().split()
    except OSError:
        return None
    return fields[0] if fields else None


def _gone(pid: int, within_s: float = 10.0) -> bool:
    """pid has exited (reaped, or a zombie entry awaiting it) within the time given."""
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] == "Z":
                    return True
        except FileNotFoundError:
            return True
        time.sleep(0.05)
    return False
