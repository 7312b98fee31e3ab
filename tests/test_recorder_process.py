"""The recorder process over real Zenoh peers on 127.0.0.1, with a publisher process."""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys
import time

import pytest
import zenoh

from nashnet.core import wire
from nashnet.core.keys import Keys
from nashnet.recorder import mcap_log as ml
from nashnet.recorder.process import recorder_argv, run_recorder
from nashnet.recorder.synthetic import SyntheticRun
from nashnet.runtime.barrier import declare_block_publisher, wait_for_roles, wait_matching
from nashnet.runtime.zconf import free_ports, loopback_config, loopback_endpoint, wait_port

PY = sys.executable
ZFLAGS = ["--no-multicast-scouting"]





def _publisher(run: str, port: int, *args: str) -> subprocess.Popen:
    return subprocess.Popen([PY, "-m", "nashnet.recorder.synthetic", "--run", run, "-e", loopback_endpoint(port),
                             "-l", "tcp/127.0.0.1:0", *ZFLAGS, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.kill()
    p.communicate(timeout=10)


def test_recorder_subprocess_records_exactly_what_was_sent(tmp_path):
    run = "rec-exact"
    (port,) = free_ports(1)
    out = tmp_path / "run.mcap"
    scen = tmp_path / "scenario.toml"
    scen.write_text('[algorithm]\nkind = "resilient"\nstep = 0.01\n')
    argv = recorder_argv(run, str(out), [f"player/{i}" for i in range(1, 6)] + ["jammer"],
                         listen=[loopback_endpoint(port)], scenario=str(scen), timeout=40,
                         extra=[*ZFLAGS, "--json"])
    rec = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    pub = None
    try:
        wait_port(port)
        pub = _publisher(run, port, "--steps", "300")
        pub_out, pub_err = pub.communicate(timeout=40)
        rec_out, rec_err = rec.communicate(timeout=40)
    finally:
        for p in (rec, pub):
            if p is not None and p.poll() is None:
                _stop(p)
    assert pub.returncode == 0, pub_err
    assert rec.returncode == 0, rec_err
    sent = json.loads(pub_out)["sent"]
    res = json.loads(rec_out)
    assert res["stopped_by"] == "reports" and res["missing"] == []
    own = Keys(run).report("recorder")
    # the report carries the counts before it; the file holds those plus the recorder's own report
    assert res["data"]["counts"] == sent
    assert res["counts"] == {**sent, own: 1}
    log = ml.read_log(out)
    assert log.closed_cleanly
    assert log.counts == {**sent, own: 1}
    assert {k: int(v) for k, v in log.metadata["counts"].items()} == {**sent, own: 1}
    assert log.metadata["scenario"]["toml"] == scen.read_text()
    assert [a.name for a in log.attachments] == ["scenario.toml"]
    # exactly the synthetic run's bytes, per key and in order
    expected: dict[str, list[bytes]] = {}
    for key, data, _ in SyntheticRun(run=run, steps=300).messages():
        expected.setdefault(key, []).append(data)
    got: dict[str, list[bytes]] = {}
    for m in log.messages:
        got.setdefault(m.topic, []).append(m.data)
    assert all(wire.decode(b).stamp for b in got.pop(own))
    assert got == expected
    assert all(m.publish_time <= m.log_time + 10**9 for m in log.messages)


def test_sigkilled_recorder_leaves_all_but_the_last_second(tmp_path, rerun_env):
    run = "rec-kill"
    (port,) = free_ports(1)
    out = tmp_path / "killed.mcap"
    argv = recorder_argv(run, str(out), ["player/1"], listen=[loopback_endpoint(port)], timeout=60, extra=ZFLAGS)
    rec = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    pub = None
    try:
        wait_port(port)
        rate = 4000
        pub = _publisher(run, port, "--kind", "steady", "--rate", str(rate), "--duration", "3.5", "--players", "4")
        # let it record for a while, then kill it in the middle of the stream
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            if out.exists() and ml.check(out)["messages"] >= 2 * rate:
                break
            time.sleep(0.1)
        time.sleep(0.7)
        t_kill = time.time_ns()
        rec.send_signal(signal.SIGKILL)
        rec.wait(10)
        pub_out, _ = pub.communicate(timeout=30)
    finally:
        for p in (rec, pub):
            if p is not None and p.poll() is None:
                _stop(p)
    assert rec.returncode == -signal.SIGKILL
    sent_total = json.loads(pub_out)["total"]
    log = ml.read_log(out)
    assert not log.closed_cleanly
    assert 0 < log.recovered_bytes <= log.file_size
    msgs = [m for m in log.messages if "/out/" in m.topic]
    assert len(msgs) >= 2 * rate and len(msgs) < sent_total
    # nothing missing up to the last recovered message, and that one is at most ~1 s before the kill
    per_key: dict[str, list[int]] = {}
    for m in msgs:
        per_key.setdefault(m.topic, []).append(wire.decode(m.data, key=m.topic).k)
    for key, ks in per_key.items():
        assert ks == list(range(len(ks))), key
    last_stamp = max(m.publish_time for m in msgs)
    assert t_kill - last_stamp <= 1.0e9, (t_kill - last_stamp) / 1e9
    # the user-facing check says so
    info = ml.check(out)
    assert not info["closed_cleanly"] and info["messages"] == len(log.messages)
    chk = subprocess.run([PY, "-m", "nashnet.recorder.replay", "--check", "--json", str(out)],
                         capture_output=True, text=True, timeout=60)
    assert chk.returncode == 3, chk.stderr
    j = json.loads(chk.stdout)
    assert j["closed_cleanly"] is False and j["messages"] == len(log.messages)
    assert j["recovered_bytes"] == log.recovered_bytes and j["file_size"] == log.file_size
    # and it still replays into a Rerun recording that says what it recovered
    rrd = tmp_path / "killed.rrd"
    rep = subprocess.run([PY, "-m", "nashnet.recorder.replay", str(out), "--save", str(rrd)], env=rerun_env,
                         capture_output=True, text=True, timeout=120, start_new_session=True)
    assert rep.returncode == 3, rep.stderr  # the .rrd is written, but messages were lost: not a success
    assert f"NOT closed cleanly: recovered {len(log.messages)} messages" in rep.stdout, rep.stdout
    assert rrd.stat().st_size > 0


@pytest.mark.parametrize("receive", ["fifo", "callback"])
def test_run_recorder_in_process_over_zenoh(tmp_path, receive):
    """run_recorder on a session of this process, a publisher on another session of this process."""
    run = f"rec-inproc-{receive}"
    keys = Keys(run)
    p1, p2 = free_ports(2)
    out = tmp_path / "in.mcap"

    async def go():
        s_rec = zenoh.open(loopback_config(p1, []))
        s_pub = zenoh.open(loopback_config(p2, [p1]))
        try:
            ready = asyncio.Event()
            task = asyncio.create_task(run_recorder(s_rec, keys, ["player/1", "player/2"], out,
                                                    {"run": {"run": run}}, None, ready=ready, timeout=20,
                                                    receive=receive))
            await ready.wait()
            await wait_for_roles(s_pub, keys, ["recorder"], 10)
            pubs = {k: declare_block_publisher(s_pub, k) for k in (keys.out(1), keys.out(2), keys.report("player/1"),
                                                                   keys.report("player/2"), keys.status("player/1"))}
            for p in pubs.values():
                await wait_matching(p, 10)
            sent: dict[str, int] = {}
            for k in range(500):
                for j in (1, 2):
                    import numpy as np

                    pubs[keys.out(j)].put(wire.Estimate(run, j, k, k * 0.01, np.zeros(2), np.zeros(2, np.int8),
                                                        np.zeros(2, np.int8)).encode())
                    sent[keys.out(j)] = sent.get(keys.out(j), 0) + 1
            pubs[keys.status("player/1")].put(wire.Status(run, "player/1", 499, 4.99, {"x": 1}).encode())
            sent[keys.status("player/1")] = 1
            for j in (1, 2):
                pubs[keys.report(f"player/{j}")].put(wire.Report(run, f"player/{j}", {"ok": True}).encode())
                sent[keys.report(f"player/{j}")] = 1
            res = await task
            return sent, res
        finally:
            s_pub.close()
            s_rec.close()

    sent, res = asyncio.run(go())
    assert res.stopped_by == "reports" and res.missing == []
    assert res.data["counts"] == sent
    assert res.counts == {**sent, keys.report("recorder"): 1}
    assert ml.read_log(out).counts == res.counts


def test_stop_event_closes_the_file_cleanly(tmp_path):
    run = "rec-stop"
    keys = Keys(run)
    (p1,) = free_ports(1)
    out = tmp_path / "stop.mcap"

    async def go():
        s = zenoh.open(loopback_config(p1, []))
        try:
            stop = asyncio.Event()
            asyncio.get_running_loop().call_later(0.5, stop.set)
            return await run_recorder(s, keys, ["player/1"], out, {}, None, stop=stop, publish_report=False)
        finally:
            s.close()

    res = asyncio.run(go())
    assert res.stopped_by == "stop" and res.missing == ["player/1"] and res.total == 0
    log = ml.read_log(out)
    assert log.closed_cleanly and log.metadata["counts"] == {}
