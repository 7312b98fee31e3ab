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
from nashnet.recorder.process import recorder_argv, run_recorder, spool_path
from nashnet.recorder.synthetic import SyntheticRun
from nashnet.runtime.door import declare_block_publisher, wait_for_roles, wait_matching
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


@pytest.mark.net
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


@pytest.mark.net
def test_sigkilled_recorder_leaves_all_but_the_last_second(tmp_path, rerun_env):
    run = "rec-kill"
    (port,) = free_ports(1)
    asked = tmp_path / "killed.mcap"
    # a json record is made at the end from the wire's bytes: a killed recorder leaves those
    out = tmp_path / "killed.msgpack.mcap"
    assert spool_path(str(asked)) == str(out)
    argv = recorder_argv(run, str(asked), ["player/1"], listen=[loopback_endpoint(port)], timeout=60, extra=ZFLAGS)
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
    assert not asked.exists()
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
    chk = subprocess.run([PY, "-m", "nashnet.display.replay", "--check", "--json", str(out)],
                         capture_output=True, text=True, timeout=60)
    assert chk.returncode == 3, chk.stderr
    j = json.loads(chk.stdout)
    assert j["closed_cleanly"] is False and j["messages"] == len(log.messages)
    assert j["recovered_bytes"] == log.recovered_bytes and j["file_size"] == log.file_size
    # and it still replays into a Rerun recording that says what it recovered
    rrd = tmp_path / "killed.rrd"
    rep = subprocess.run([PY, "-m", "nashnet.display.replay", str(out), "--save", str(rrd)], env=rerun_env,
                         capture_output=True, text=True, timeout=120, start_new_session=True)
    assert rep.returncode == 3, rep.stderr  # the .rrd is written, but messages were lost: not a success
    assert f"NOT closed cleanly: recovered {len(log.messages)} messages" in rep.stdout, rep.stdout
    assert rrd.stat().st_size > 0
    # and `nashnet export` makes the json record the recorder did not get to make
    ex = subprocess.run([PY, "-m", "nashnet", "export", str(out), "--json"], capture_output=True, text=True, timeout=120)
    assert ex.returncode == 3, ex.stderr  # exported, from a source that was not closed cleanly
    res = json.loads(ex.stdout)
    assert res["out"] == str(tmp_path / "killed.json.mcap") and res["messages"] == len(log.messages)
    back = ml.read_log(res["out"])
    assert back.closed_cleanly and set(back.encodings) == {"json"}  # every channel json
    assert [m[4] for m in back.messages] == [m[4] for m in log.messages]


@pytest.mark.parametrize("receive", ["fifo", "callback"])
@pytest.mark.net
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


@pytest.mark.net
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


@pytest.mark.net
@pytest.mark.parametrize("json_at", ["close", "live"])
def test_a_tap_fed_recorder_writes_the_taps_items_and_hears_nothing_hot_directly(tmp_path, json_at):
    """feed="tap": the jammer's batches become messages on their own topics at the jammer's
    clock; a put straight on out/* or in/* never reaches the recorder (that is the point: no
    second destination for a hot put); a malformed tap is dropped and counted, a skipped seq
    is counted as a gap; the cold keys are recorded as before. The same record whether the JSON
    is made as messages arrive (live) or from the spool of whole taps when the run ends (close)."""
    import numpy as np

    run = "rec-tap"
    keys = Keys(run)
    p1, p2 = free_ports(2)
    out = tmp_path / "tap.mcap"
    t0 = 1_800_000_000_000_000_000

    def est(j, k):
        return wire.Estimate(run, j, k, k * 0.01, np.full(2, float(k)), np.zeros(2, np.int8), np.zeros(2, np.int8)).encode()

    taps = []  # (seq, items)
    for seq in (0, 1, 3):  # 2 never comes: a gap
        items = []
        for k in range(seq * 10, seq * 10 + 10):
            items += [["out/1", t0 + 100 * k, est(1, k)], ["out/2", t0 + 100 * k + 1, est(2, k)],
                      ["in/1", t0 + 100 * k + 2, wire.Bundle.assemble(run, 1, k, [est(2, k)], [])]]
        items.append(["out/9x", t0 + 100 * seq * 10 + 5, b"\x93garbage as it arrived"])
        taps.append((seq, items))

    async def go():
        s_rec = zenoh.open(loopback_config(p1, []))
        s_pub = zenoh.open(loopback_config(p2, [p1]))
        try:
            ready = asyncio.Event()
            task = asyncio.create_task(run_recorder(s_rec, keys, ["player/1", "jammer"], out, {}, None, ready=ready,
                                                    timeout=20, feed="tap", json_at=json_at))
            await ready.wait()
            await wait_for_roles(s_pub, keys, ["recorder"], 10)
            pubs = {k: declare_block_publisher(s_pub, k) for k in (keys.tap(), keys.out(1), keys.inbox(2),
                                                                   keys.report("player/1"), keys.report("jammer"),
                                                                   keys.jam(1, 2))}
            for k in (keys.tap(), keys.report("jammer")):
                await wait_matching(pubs[k], 10)
            for k in range(50):  # hot keys straight: not subscribed, never recorded
                pubs[keys.out(1)].put(est(1, k))
                pubs[keys.inbox(2)].put(b"\x93noise")
            pubs[keys.jam(1, 2)].put(wire.AttackEvent(run, (1, 2), True, 3, 0.03).encode())
            for seq, items in taps:
                pubs[keys.tap()].put(wire.Tap.pack(run, seq, items))
            pubs[keys.tap()].put(b"\x93not a tap")
            pubs[keys.tap()].put(wire.Tap.pack(run, 9, [["flag/1/2", 1, b"x"]]))  # out and in only
            pubs[keys.report("player/1")].put(wire.Report(run, "player/1", {}).encode())
            pubs[keys.report("jammer")].put(wire.Report(run, "jammer", {}).encode())
            return await task
        finally:
            s_pub.close()
            s_rec.close()

    res = asyncio.run(go())
    assert res.stopped_by == "reports" and res.missing == []
    tap = res.data["tap"]
    assert tap["messages"] == 3 and tap["gaps"] == 1
    assert tap["items"] == sum(len(items) for _, items in taps)
    assert tap["rejected"]["total"] == 2 and tap["rejected"]["reasons"] == {"bad_msgpack": 1, "bad_field:items": 1}
    log = ml.read_log(out)
    want = sorted((keys.prefix + "/" + s, t, d) for _, items in taps for s, t, d in items)
    got = sorted((m.topic, m.log_time, m.data) for m in log.messages
                 if "/out/" in m.topic or "/in/" in m.topic)
    assert got == want  # every item, at the jammer's clock; nothing put on out/in directly
    assert keys.tap() not in log.counts  # a tap is the transport, its items are the record
    assert log.counts[keys.jam(1, 2)] == 1 and log.counts[keys.report("jammer")] == 1
    junk = [m for m in log.messages if m.data == b"\x93garbage as it arrived"]
    assert len(junk) == 3 and all(m.publish_time == m.log_time for m in junk)  # no stamp: the log time
    assert res.no_stamp == 3  # and counted, as a message on its own key would be
    assert res.counts == log.counts
    assert set(log.encodings) == {"json"}  # every channel json, none msgpack
    assert not (tmp_path / "tap.msgpack.mcap").exists()  # the spool is gone once the record is made
    assert ("json_at_close" in res.data) == (json_at == "close")


def test_the_jammers_tap_buffer_batches_in_order_and_leaves_out_what_no_tap_can_carry():
    """The jammer's side of the tap, on its own (its puts collected in a list): nothing leaves
    before the start gate opens; then a tap leaves when 20 ms have passed or 48 KB are waiting,
    with seq counting up and every item verbatim; a key no tap may carry is counted, not sent
    (one odd key must not make the recorder reject a whole tap)."""
    from nashnet.attacker.jammer import TapBuffer

    class Sink:
        def __init__(self):
            self.sent = []

        def put(self, data):
            self.sent.append(data)

    keys = Keys("tb")
    sink = Sink()
    tb = TapBuffer(sink, keys.run, keys.prefix)
    tb.add(keys.out(1), b"before the gate")
    time.sleep(0.03)
    tb.add(keys.out(2), b"still before")
    assert sink.sent == []  # the recorder may not be listening yet
    tb.open = True
    tb.add(keys.inbox(1), b"x" * 10)  # 20 ms have passed since the buffer began: all three go
    tb.add(f"{keys.prefix}/out/" + "y" * 300, b"a forger's key")  # too long for a tap: skipped
    for i in range(60):  # 60 KB at once: at least one tap leaves for its size
        tb.add(keys.out(3), bytes(1024))
    tb.flush()
    taps = [wire.decode(d, run=keys.run, key=keys.tap()) for d in sink.sent]
    assert [t.seq for t in taps] == list(range(len(taps))) and len(taps) >= 3
    items = [it for t in taps for it in t.items]
    assert [(s, d) for s, _, d in items[:3]] == [("out/1", b"before the gate"), ("out/2", b"still before"),
                                                 ("in/1", b"x" * 10)]
    assert len(items) == 63 and all(s == "out/3" for s, _, _ in items[3:])
    assert [t for _, t, _ in items] == sorted(t for _, t, _ in items)  # the jammer's clock, in order
    assert tb.stats() == {"messages": len(taps), "items": 63, "unsent": 0, "skipped": 1}
