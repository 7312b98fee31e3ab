"""The networked runtime: real player and jammer processes over real Zenoh peers on
127.0.0.1, compared with the reference simulator."""
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh

import nashnet
from nashnet.core.keys import Keys
from nashnet.runtime import zconf
from nashnet.runtime.launcher import run

from conftest import energy_dict


pytestmark = pytest.mark.net  # the whole file starts Zenoh peers / child processes


def rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def assert_matches_simulation(res, sc):
    sim = nashnet.simulate(sc, tol=res.tol)
    assert res.ok, res.problems
    assert rel(res.final_estimates, sim.final_estimates) < 1e-9
    # the whole relative-error curve, step by step
    assert np.all(np.isfinite(res.error))
    assert rel(res.error, sim.error) < 1e-9
    assert res.time_to_tol == sim.time_to_tol
    return sim


@pytest.mark.parametrize("attack", [True, False], ids=["attack", "calm"])
def test_lockstep_carrier_reproduces_the_simulator_energy(tmp_path, attack):
    sc = nashnet.scenario_from_dict(energy_dict(duration=6.0, attack=attack))
    res = run(sc, out_dir=tmp_path, record=False, timeout=120)
    sim = assert_matches_simulation(res, sc)
    # the jammer dropped exactly the (edge, step) pairs the schedule denies
    assert res.messages["dropped"] == sim.denied_pairs == int(sc.denied().sum())
    assert (res.messages["dropped"] > 0) == attack
    assert res.messages["jam_notices"] == res.messages["dropped"]
    assert res.messages["sent"] == sc.N * sc.steps
    assert res.messages["delivered"] == len(sc.graph.edges) * sc.steps - res.messages["dropped"]
    for e in res.edges:  # every count adds up, per edge
        assert e["sent"] == e["forwarded"] + e["dropped"]
        assert e["forwarded"] == e["received"] == e["jammer_received"] - e["dropped"]
    # the psi handshake ran: every denied-then-restored channel was flagged both ways
    flags_sent = sum(r["flags_sent"] for role, r in res.reports.items() if role.startswith("player/"))
    flags_recv = sum(r["flags_received"] for role, r in res.reports.items() if role.startswith("player/"))
    assert flags_sent == flags_recv and (flags_sent > 0) == attack


def test_lockstep_carrier_reproduces_the_simulator_cournot(tmp_path):
    sc = nashnet.load_scenario(nashnet.core.scenario.bundled("cournot")).with_changes(duration=4.0)
    res = run(sc, out_dir=tmp_path, record=False, timeout=120)
    sim = assert_matches_simulation(res, sc)
    assert res.messages["dropped"] == sim.denied_pairs > 0


def effective_denied(res, sc):
    """(steps, E) mask of what each receiver really took as lost (timeout detection)."""
    col = {tuple(e): c for c, e in enumerate(sc.edge_index())}
    mask = np.zeros((sc.steps, len(col)), bool)
    for role, rep in res.reports.items():
        if role.startswith("player/"):
            i = rep["player"]
            for j, ks in rep["lost_steps"].items():
                mask[ks, col[(i, int(j))]] = True
    return mask


def test_timeout_detection_on_loopback(tmp_path):
    """Timeout detection: a denied message is simply absent and the receiver's deadline says
    so. A receiver waiting out a deadline delays its own next estimate, so downstream
    players may time out too and then see that estimate arrive late: counted, not used.
    Wherever no message missed its deadline the run is the simulator's: the trajectory
    equals a simulation under exactly the losses the players saw."""
    from nashnet.core.dynamics import simulate_arrays

    d = energy_dict(duration=3.0, attack=False, detection="timeout", deadline_ms=150)
    d["attack"] = {"kind": "intervals", "intervals": [{"edge": [1, 5], "start": 0.5, "duration": 0.05},
                                                      {"edge": [3, 2], "start": 1.5, "duration": 0.03}]}
    sc = nashnet.scenario_from_dict(d)
    res = run(sc, out_dir=tmp_path, record=False, timeout=120)
    assert res.ok, res.problems
    assert res.messages["jam_notices"] == 0
    lost = effective_denied(res, sc)
    denied = sc.denied()
    assert res.messages["dropped"] == int(denied.sum()) == 8
    assert np.all(lost[denied])  # every dropped message was detected as lost
    assert lost.sum() == res.messages["lost"] == res.messages["dropped"] + res.messages["late"]
    # global switching: every player switches on the jammer's announcement (the schedule's denials),
    # a player that took a late message as lost only on its own evidence (docs/protocol.md)
    sim = simulate_arrays(sc.game, sc.graph, sc.law, lost, sc.X0, sc.x_star, announced=denied.any(axis=1))
    assert rel(res.final_estimates, sim.final) < 1e-9
    assert rel(res.error, sim.error) < 1e-9


def test_timeout_detection_counts_late_messages(tmp_path):
    """A deadline shorter than a hop: messages arrive after it, are counted as late and
    not used; nothing is lost silently (received = forwarded still holds)."""
    sc = nashnet.scenario_from_dict(energy_dict(duration=1.0, attack=False, detection="timeout",
                                                deadline_ms=0.05))
    res = run(sc, out_dir=tmp_path, record=False, timeout=120)
    assert res.messages["late"] > 0
    assert res.messages["lost"] >= res.messages["late"]
    assert res.ok, res.problems  # the counts add up even so
    assert res.messages["delivered"] == len(sc.graph.edges) * sc.steps


def test_realtime_converges_and_reports_jitter(tmp_path):
    # 60 s of algorithm time: ~1e-7 when unloaded, so a loaded machine (late ticks, staler
    # data) still has orders of magnitude to spare below 1e-4
    d = energy_dict(duration=60.0, attack=True, mode="realtime", rate_hz=300)
    d["algorithm"]["step"] = 0.02
    sc = nashnet.scenario_from_dict(d)
    res = run(sc, out_dir=tmp_path, record=True, timeout=120)  # recorded: the jammer taps one relay at a time
    rt = res.to_dict()["realtime"]
    assert not [p for p in res.problems if "recorded" in p or "recorder" in p], res.problems
    rec = res.reports["recorder"]
    assert rec["feed"] == "tap" and rec["tap"]["items"] == res.reports["jammer"]["tap"]["items"] > sc.steps
    if any("could not keep 300 Hz" in p for p in res.problems):
        # a machine too loaded for the rate: the run says so and fails, never passes as normal
        assert not res.ok and sum(r["ticks_late"] for r in rt.values()) > 0.01 * sc.steps
    else:
        assert res.ok, res.problems
        assert res.relative_error < 1e-4
    assert set(rt) == {f"player/{i}" for i in range(1, 6)}
    for r in rt.values():
        assert r["tick_jitter_ms"]["p50"] >= 0 and r["data_age_ms"]["p50"] > 0
        assert 0 <= r["ticks_late"] <= sc.steps  # a loaded machine is said to have missed its rate


def test_baseline_runs_over_the_same_network(tmp_path):
    sc = nashnet.scenario_from_dict(energy_dict(duration=3.0))
    res = run(sc, out_dir=tmp_path, record=False, timeout=120, compare_baseline=True)
    assert res.baseline is not None and res.baseline.algorithm == "baseline/hold"
    base_sim = nashnet.simulate(sc.with_changes(kind="baseline", on_loss="hold"))
    assert rel(res.baseline.final_estimates, base_sim.final_estimates) < 1e-9
    assert res.baseline.messages["dropped"] == res.messages["dropped"] > 0
    assert "baseline" in res.to_dict()


def start_run(sc, tmp_path, run_id, seed, out):
    """The run (insecure: the test's own session speaks on its keys) in a thread; out["res"] after join."""
    t = threading.Thread(target=lambda: out.setdefault("res", run(
        sc, out_dir=tmp_path, record=False, timeout=120, run_id=run_id, seed_port=seed, insecure=True)))
    t.start()
    return t


def test_malformed_messages_are_dropped_and_counted(tmp_path):
    """Garbage on the players' and the jammer's keys during a run: dropped, counted, and the
    trajectory is exactly the simulator's. 2,000 steps: the garbage comes from a session that
    knows only the seed and must find the players and the jammer by gossip first; 400 steps
    could end before it had (seen in CI, once lockstep ran at ~1,000 steps/s)."""
    sc = nashnet.scenario_from_dict(energy_dict(duration=20.0))
    seed = zconf.free_ports(1)[0]
    run_id = "garbage-test"
    out = {}
    t = start_run(sc, tmp_path, run_id, seed, out)
    keys = Keys(run_id)
    s = zenoh.open(zconf.loopback_config(None, [seed]))
    try:
        bad = [b"", b"\xc1", b"\x93\x01\x02\x03", b"not msgpack at all",
               __import__("msgpack").packb({"v": 1, "kind": "est", "run": run_id})]
        deadline = time.monotonic() + 60
        while t.is_alive() and time.monotonic() < deadline:
            for key in (keys.out(1), keys.inbox(2), keys.flag(1, 2), keys.out(3)):
                for b in bad:
                    s.put(key, b)
            time.sleep(0.05)
    finally:
        t.join(120)
        s.close()
    res = out["res"]
    assert_matches_simulation(res, sc)
    assert res.messages["rejected"] > 0
    jam_rej = res.reports["jammer"]["rejected"]
    assert jam_rej["total"] > 0


def run_replaying_player_2(sc, tmp_path, run_id, idle=lambda s, keys: None):
    """Run sc while an outside session puts every estimate of player 2 a second time, byte for
    byte (BLOCK: DROP could lose copies); ``idle(session, keys)`` runs whenever no estimate is
    waiting. Returns (the run's result, the copies put)."""
    seed = zconf.free_ports(1)[0]
    out, keys = {}, Keys(run_id)
    s = zenoh.open(zconf.loopback_config(None, [seed]))
    replayed: list[bytes] = []
    sub = s.declare_subscriber(keys.out(2))  # a FIFO: the copies are put from this thread
    t = start_run(sc, tmp_path, run_id, seed, out)
    try:
        while t.is_alive():
            sample = sub.try_recv()
            if sample is None:
                idle(s, keys)
                time.sleep(0.001)
                continue
            b = sample.payload.to_bytes()
            if b not in replayed:  # else our own copy, delivered back to this session
                replayed.append(b)
                s.put(keys.out(2), b, congestion_control=zenoh.CongestionControl.BLOCK)
    finally:
        t.join(120)
        sub.undeclare()
        s.close()
    return out["res"], replayed


def test_duplicate_estimates_are_dropped_and_counted(tmp_path):
    """Every estimate of player 2 published a second time (a replay, byte for byte): the jammer
    relays each (sender, step) once, counts the copies as duplicate, every per-edge count still
    adds up, and the run is exactly the simulator's. 2,000 steps, as above: the copying session
    must first be found by player 2."""
    sc = nashnet.scenario_from_dict(energy_dict(duration=20.0))
    res, replayed = run_replaying_player_2(sc, tmp_path, "duplicate-test")
    assert_matches_simulation(res, sc)
    dup = res.reports["jammer"]["rejected"]["reasons"].get("duplicate", 0)
    assert len(replayed) > 0 and dup > 0
    # each copy is dropped once per out-edge of player 2; the last few copies may reach the
    # jammer after its report (the players are done by then)
    deg = len(sc.graph.out_neighbours(1))
    assert dup % deg == 0 and len(replayed) * deg // 2 <= dup <= len(replayed) * deg
    assert res.reports["jammer"]["forwarded"]["1,2"] + res.reports["jammer"]["dropped"]["1,2"] == sc.steps


def test_lockstep_without_a_jammer_reproduces_the_simulator(tmp_path):
    """runtime.jammer = false: the players hear their in-neighbours on out/<j> directly, one hop.
    Garbage on those keys and a byte-for-byte replay of every estimate of player 2 reach the
    players themselves (no jammer filters them): each is dropped and counted where it lands,
    no duplicate is taken as received, and the run is exactly the simulator's."""
    sc = nashnet.scenario_from_dict(energy_dict(duration=20.0, attack=False, jammer=False))
    run_id = "nojammer-test"
    bad = [b"", b"\xc1", b"not msgpack at all", __import__("msgpack").packb({"v": 1, "kind": "est", "run": run_id})]

    def garbage(s, keys):
        for b in bad:
            s.put(keys.out(1), b)
        time.sleep(0.001)
    res, replayed = run_replaying_player_2(sc, tmp_path, run_id, idle=garbage)
    assert "jammer" not in res.reports
    assert_matches_simulation(res, sc)
    assert res.messages["sent"] == sc.N * sc.steps
    assert res.messages["delivered"] == len(sc.graph.edges) * sc.steps  # each edge's step once, no copy
    assert res.messages["dropped"] == res.messages["jam_notices"] == 0
    players = {int(role.split("/")[1]): r for role, r in res.reports.items() if role.startswith("player/")}
    for i, r in players.items():
        assert all(v == sc.steps for v in r["received"].values()), (i, r["received"])
    dup = sum(players[m + 1]["rejected"]["reasons"].get("duplicate", 0) for m in sc.graph.out_neighbours(1))
    deg = len(sc.graph.out_neighbours(1))
    assert len(replayed) > 0 and len(replayed) * deg // 2 <= dup <= len(replayed) * deg
    garbage = sum(players[m + 1]["rejected"]["total"] for m in sc.graph.out_neighbours(0))
    assert garbage > 0


def _children_of_run(run_id):
    out = subprocess.run(["pgrep", "-f", run_id], capture_output=True, text=True).stdout.split()
    return [int(p) for p in out if int(p) != os.getpid()]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_stopping_the_launcher_stops_every_child(tmp_path, sig):
    scen = tmp_path / "long.json"
    import json
    scen.write_text(json.dumps(energy_dict(duration=600.0)))
    run_id = f"stoptest-{sig.name.lower()}"
    # SIGINT at its default, whatever ours is: a shell script's background job (`.ci/run &`)
    # starts with SIGINT ignored, an ignored signal stays ignored across exec, and a launcher
    # that inherits that rightly ignores Ctrl-C as any background job does (it hung here so)
    p = subprocess.Popen([sys.executable, "-m", "nashnet", "run", str(scen), "--no-record", "--run", run_id,
                          "--out", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(_children_of_run(run_id)) < 7:
            time.sleep(0.2)
        assert len(_children_of_run(run_id)) >= 7, "players and jammer did not start"
        time.sleep(1.0)
        p.send_signal(signal.SIGUSR1)  # a stack dump, and nothing else: it keeps running
        time.sleep(0.5)
        assert p.poll() is None, "SIGUSR1 stopped the launcher"
        p.send_signal(sig)
        try:
            p.wait(30)
        except subprocess.TimeoutExpired:  # say what it waits on: its threads' stacks (SIGUSR1)
            p.send_signal(signal.SIGUSR1)
            time.sleep(1.0)
            os.killpg(p.pid, signal.SIGKILL)
            err = p.communicate(timeout=10)[1].decode(errors="replace")
            pytest.fail(f"the launcher did not exit within 30 s of {sig.name}; its stderr:\n{err[-6000:]}")
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and _children_of_run(run_id):
            time.sleep(0.2)
        assert _children_of_run(run_id) == []
        assert p.returncode != 0
        assert "most recent call first" in p.communicate(timeout=10)[1].decode(errors="replace")
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
        for pid in _children_of_run(run_id):
            os.kill(pid, signal.SIGKILL)
