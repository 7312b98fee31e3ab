"""``nashnet run --attach``: the coordinator of players, a jammer and a recorder started
elsewhere. Here they are started by hand, each its own process on 127.0.0.1 the way a
container or another host would start it, and the coordinator comes last; every process
finds the others through the coordinator's endpoint (gossip scouting meshes the rest)."""
import os
import secrets
import signal
import subprocess
import threading
import time

import pytest
import zenoh

from nashnet.core.keys import Keys, player_role
from nashnet.runtime.zconf import free_ports, loopback_config, loopback_endpoint

from deploy_util import NASHNET, Procs, check_attach_run, short_energy


def peers_of_player(sc, i: int, record: bool = True) -> str:
    """Whom player i waits for before step 0 (what ``nashnet run`` passes its own players):
    the jammer, the recorder and every in- and out-neighbour."""
    nb = sorted(set(sc.graph.in_neighbours(i - 1).tolist()) | set(sc.graph.out_neighbours(i - 1).tolist()))
    return ",".join(["jammer"] + (["recorder"] if record else []) + [player_role(j + 1) for j in nb])


def start_participants(procs: Procs, sc, scen, run_id: str, seed: int, mcap=None, extra=()) -> None:
    """The recorder (if ``mcap``), the jammer and every player, each dialling the seed;
    ``extra``: flags every one of them gets."""
    N = sc.N
    rec_port, jam_port, *player_ports = free_ports(2 + N)

    def zflags(port):
        return ["-l", loopback_endpoint(port), "-e", loopback_endpoint(seed), "--no-multicast-scouting"]

    common = ["--scenario", str(scen), "--run", run_id, "--json", "--start-timeout", "30", *extra]
    players = [player_role(i) for i in range(1, N + 1)]
    if mcap is not None:
        procs.start("recorder", [*NASHNET, "recorder", *common, "--out", str(mcap), "--players", str(N),
                                 "--expect", "jammer", "--feed", "tap", "--timeout", "60", *zflags(rec_port)])
    procs.start("jammer", [*NASHNET, "jammer", *common, *(["--tap"] if mcap is not None else []), "--peers",
                           ",".join(players + (["recorder"] if mcap is not None else [])), *zflags(jam_port)])
    for i, port in zip(range(1, N + 1), player_ports):
        procs.start(player_role(i), [*NASHNET, "player", *common, "--id", str(i),
                                     "--peers", peers_of_player(sc, i, mcap is not None), *zflags(port)])


def coordinator(scen, run_id: str, seed: int, out_dir, *extra: str) -> list[str]:
    return [*NASHNET, "run", str(scen), "--attach", "--run", run_id, "--json", "--timeout", "60",
            "--out", str(out_dir), "-l", loopback_endpoint(seed), "--no-multicast-scouting", *extra]


@pytest.mark.net
def test_attach_coordinates_processes_started_by_hand(tmp_path):
    sc, scen = short_energy(tmp_path, duration=4.0)
    run_id = f"attach-{os.getpid()}-{secrets.token_hex(3)}"
    (seed,) = free_ports(1)
    mcap = tmp_path / "attach.mcap"
    procs = Procs(tmp_path)
    try:
        start_participants(procs, sc, scen, run_id, seed, mcap)
        # last, as after `docker compose up` of everything else: the seed every process dials
        procs.start("coordinator", coordinator(scen, run_id, seed, tmp_path / "runs"))
        codes = procs.wait(list(procs.procs), timeout=60)
    finally:
        procs.stop_all()
    assert codes == {name: 0 for name in procs.procs}, procs.logs()
    # no process left behind
    assert all(p.poll() is not None for p in procs.procs.values())
    left = subprocess.run(["pgrep", "-f", f"--run {run_id}"], check=False, capture_output=True, text=True).stdout.split()
    assert left == []

    out = {name: procs.json(name) for name in procs.procs}
    assert out["recorder"]["path"] == str(mcap)
    check_attach_run(sc, out, run_id)


@pytest.mark.net
def test_attach_says_so_when_the_participants_run_another_scenario(tmp_path):
    """The coordinator loads its own copy of the scenario; the start carries its digest, so
    participants started from another file refuse to step, say why, and the run fails at once
    (exit 1, naming the difference), instead of a wrong summary or a wait for the timeout."""
    sc, scen = short_energy(tmp_path, duration=1.0)
    (tmp_path / "coord").mkdir()
    other_sc, other = short_energy(tmp_path / "coord", duration=1.5)
    assert other_sc.digest() != sc.digest()
    run_id = f"mismatch-{os.getpid()}-{secrets.token_hex(3)}"
    (seed,) = free_ports(1)
    procs = Procs(tmp_path)
    try:
        start_participants(procs, sc, scen, run_id, seed)
        procs.start("coordinator", coordinator(other, run_id, seed, tmp_path / "runs", "--no-record"))
        codes = procs.wait(list(procs.procs), timeout=40)
    finally:
        procs.stop_all()
    assert codes == {name: 1 for name in procs.procs}, procs.logs()
    mine, theirs = sc.digest(), other_sc.digest()
    for name in procs.procs:
        if name != "coordinator":
            assert f"digest {mine}) is not the coordinator's (digest {theirs})" in procs.stderr(name), name
    err = procs.stderr("coordinator")
    assert "gave up" in err and "start every participant with the same scenario file" in err, err


@pytest.mark.net
def test_attach_notices_a_participant_that_dies(tmp_path):
    """A player killed mid-run (SIGKILL: no report, no goodbye) drops its liveliness token
    with its session; the coordinator fails the run within seconds, naming it, instead of
    waiting out --timeout."""
    sc, scen = short_energy(tmp_path, duration=200.0)  # far longer than the test waits
    run_id = f"crash-{os.getpid()}-{secrets.token_hex(3)}"
    (seed,) = free_ports(1)
    procs = Procs(tmp_path)
    try:
        start_participants(procs, sc, scen, run_id, seed)
        procs.start("coordinator", coordinator(scen, run_id, seed, tmp_path / "runs", "--no-record"))
        # once the run is under way (player 3 published its status of step 0), kill it outright
        (watch_port,) = free_ports(1)
        watcher = zenoh.open(loopback_config(watch_port, [seed]))
        try:
            stepping = threading.Event()
            watcher.declare_subscriber(Keys(run_id).status("player/3"), lambda _s: stepping.set())
            assert stepping.wait(30), "player 3 never started stepping: " + procs.logs()
        finally:
            watcher.close()
        os.kill(procs.procs["player/3"].pid, signal.SIGKILL)
        t_kill = time.monotonic()
        codes = procs.wait(["coordinator"], timeout=30)
        waited = time.monotonic() - t_kill
    finally:
        procs.stop_all()
    assert codes == {"coordinator": 1}, procs.logs()
    err = procs.stderr("coordinator")
    assert "player/3 went away (its liveliness token was dropped) before it reported" in err, err
    assert waited < 15, waited  # not the 60 s --timeout


def test_a_jammer_and_recorder_started_with_mismatched_tap_flags_are_named():
    """Hand-made deployments: --tap on the jammer goes with --feed tap on the recorder. Either
    one alone is said, with the fix, beside the per-key counts that then fall short."""
    from nashnet.runtime.launcher import _check_recorded

    P = "nashnet/r"
    players = {"player/1": {"published": {f"{P}/out/1": 10}}}
    # the recorder waits for taps that never come
    probs = _check_recorded({}, {**players, "jammer": {"published": {f"{P}/in/1": 10}}}, 0,
                            tap={"messages": 0})
    assert "start it with --tap" in probs[0]
    assert f"{P}/out/1: sent 10, recorded 0" in probs and f"{P}/in/1: sent 10, recorded 0" in probs
    # the jammer taps, the recorder also subscribed to everything
    jam = {"published": {f"{P}/in/1": 10, f"{P}/tap/jammer": 2}}
    rec = {f"{P}/out/1": 10, f"{P}/in/1": 10, f"{P}/tap/jammer": 2}
    probs = _check_recorded(rec, {**players, "jammer": jam}, 0)
    assert len(probs) == 1 and "both with, or both without" in probs[0]
    # matched: nothing to say, and a lost tap is a count that falls short
    tapped = {f"{P}/out/1": 10, f"{P}/in/1": 10}
    assert _check_recorded(tapped, {**players, "jammer": jam}, 0, tap={"messages": 2}) == []
    assert _check_recorded(tapped, {**players, "jammer": jam}, 0, tap={"messages": 1}) == [
        f"{P}/tap/jammer: sent 2, recorded 1"]


@pytest.mark.net
def test_a_killed_participant_fails_the_run_and_every_other_process_exits(tmp_path):
    """`docker kill` of one player, done to a process: the coordinator fails the run naming
    it, and the jammer, the recorder and the other players, whom nobody coordinates any more,
    exit within seconds (not after their 30 s stall timeout), each saying why; the MCAP is
    closed cleanly."""
    sc, scen = short_energy(tmp_path, duration=2000.0)  # far longer than the test waits
    run_id = f"kill-{os.getpid()}-{secrets.token_hex(3)}"
    (seed,) = free_ports(1)
    mcap = tmp_path / "kill.mcap"
    procs = Procs(tmp_path)
    try:
        start_participants(procs, sc, scen, run_id, seed, mcap)
        procs.start("coordinator", coordinator(scen, run_id, seed, tmp_path / "runs"))
        with zenoh.open(loopback_config(None, [seed])) as s:  # wait until the run is stepping
            got = threading.Event()
            sub = s.declare_subscriber(Keys(run_id).out(1), lambda _s: got.set())
            assert got.wait(60), procs.logs()
            sub.undeclare()
        assert all(p.poll() is None for p in procs.procs.values()), procs.logs()
        os.killpg(procs.procs["player/2"].pid, signal.SIGKILL)
        t_kill = time.monotonic()
        others = [n for n in procs.procs if n != "player/2"]
        codes = procs.wait(others, timeout=25)
        took = time.monotonic() - t_kill
    finally:
        procs.stop_all()
    assert all(c is not None for c in codes.values()), (codes, procs.logs())
    assert took < 20, f"the others took {took:.1f} s to exit"  # their stall timeout is 30 s
    print(f"\nkill to every other process exited: {took:.1f} s")
    assert codes["coordinator"] != 0 and "player/2" in procs.stderr("coordinator"), procs.logs()
    for name in others:
        if name != "coordinator":
            assert codes[name] != 0, (name, procs.logs())
    for name in ["jammer"] + [player_role(i) for i in (1, 3, 4, 5)]:
        assert "coordinator (launcher) went away" in procs.stderr(name), (name, procs.stderr(name))
    assert "coordinator (launcher) went away" in procs.stderr("recorder"), procs.stderr("recorder")
    from nashnet.recorder.mcap_log import read_log
    assert read_log(mcap).closed_cleanly


@pytest.mark.net
def test_with_exit_with_coordinator_the_coordinator_exits_first_and_everyone_with_0(tmp_path):
    """What `docker compose up --exit-code-from coordinator` needs: the first process to exit is
    the coordinator, with the run's code, and then every participant, with 0 (within the grace
    after the coordinator's token went)."""
    from nashnet.runtime.node import COORDINATOR_GRACE_S

    sc, scen = short_energy(tmp_path, duration=4.0)
    run_id = f"exitw-{os.getpid()}-{secrets.token_hex(3)}"
    (seed,) = free_ports(1)
    procs = Procs(tmp_path)
    exited: dict[str, float] = {}

    def note():
        for n, p in procs.procs.items():
            if n not in exited and p.poll() is not None:
                exited[n] = time.monotonic()
    try:
        start_participants(procs, sc, scen, run_id, seed, tmp_path / "x.mcap", extra=["--exit-with-coordinator"])
        procs.start("coordinator", coordinator(scen, run_id, seed, tmp_path / "runs"))
        codes = procs.wait(list(procs.procs), timeout=90, poll=note)
        note()
    finally:
        procs.stop_all()
    assert codes == {name: 0 for name in procs.procs}, procs.logs()
    first = min(exited, key=exited.get)
    assert first == "coordinator", (sorted(exited.items(), key=lambda kv: kv[1]), procs.logs())
    last = max(exited.values())
    assert last - exited["coordinator"] < COORDINATOR_GRACE_S + 10, procs.logs()
