"""Security: an intruder on a run's Zenoh network, without credentials and with valid
credentials for the wrong role, forges estimates, jam notices, reports, starts and flags.
On an authenticated run (the default) nothing of it arrives: the run equals the simulator.
On an --insecure run the same intruder is named in the run's problems."""
import asyncio
import json
import os
import stat
import threading
import time

import numpy as np
import pytest
import zenoh

import nashnet
from nashnet.cli import main
from nashnet.core import wire
from nashnet.core.scenario import bundled
from nashnet.core.keys import Keys
from nashnet.runtime import credentials as cr
from nashnet.runtime import zconf
from nashnet.runtime.launcher import run

from conftest import energy_dict

DROP = zenoh.CongestionControl.DROP  # the intruders' puts: a forger must never block the test


def rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def forgeries(run_id: str, sc, k: int, impersonate: bool = True) -> list[tuple[str, bytes]]:
    """Well-formed messages that would change the run if anyone used them. ``impersonate``:
    also player 1's estimate exactly as player 1 would send it (on an insecure run nothing in
    the application can tell it from the real one: it stalls or bends the run)."""
    keys, N, x = Keys(run_id, sc.N), sc.N, np.full(sc.game.n, 1e3)
    psi = np.zeros(N, np.int8)
    est = lambda src: wire.Estimate(run=run_id, src=src, k=k, t=k * sc.law.h, x=x, psi_in=psi,  # noqa: E731
                                    psi_out=psi)
    out = [(keys.out(1), est(1).encode())] if impersonate else []  # player 1's estimate, forged
    out += [(keys.out(1), est(3).encode()),                          # key and body disagree
           (f"{keys.prefix}/flag/1/2", wire.Flag(run=run_id, src=1, dst=2, k=k, psi=1).encode()),
           (keys.report("player/1"), wire.Report(run=run_id, role="player/1",
                                                 data={"final": x.tolist(), "sent": 1}).encode()),
           (keys.start(), wire.Start(run=run_id, epoch_ns=time.time_ns(),
                                     data={"steps": sc.steps, "scenario": "0" * 16}).encode())]
    if hasattr(wire, "Bundle"):  # the jammer's relay: estimates and carrier notices for player 1
        out.append((f"{keys.prefix}/in/1", wire.Bundle(run=run_id, dst=1, k=k, est=(est(2),), jam=(5,)).encode()))
    return out


def attack_run(tmp_path, sc, intruders, insecure=False):
    """Run ``sc`` in a thread while ``intruders`` (callables returning Zenoh sessions, given the
    run directory) publish forgeries for every step until the run ends."""
    run_id = f"sec-{'insecure' if insecure else 'auth'}"
    seed = zconf.free_ports(1)[0]
    out = {}
    def target():
        try:
            out["res"] = run(sc, out_dir=tmp_path, record=False, timeout=120, run_id=run_id, seed_port=seed,
                             insecure=insecure)
        except RuntimeError as exc:  # the run failed, and says why
            out["res"] = exc

    t = threading.Thread(target=target)
    t.start()
    run_dir = tmp_path / run_id
    sessions, sent = [], 0
    try:
        deadline = time.monotonic() + 30
        while not insecure and not (run_dir / cr.DIR_NAME / "player-2.json").exists():
            assert time.monotonic() < deadline, "no credentials were written"
            time.sleep(0.05)
        sessions = [make(run_dir, seed) for make in intruders]
        k = 0
        while t.is_alive():
            for s in sessions:
                for key, payload in forgeries(run_id, sc, k % sc.steps, impersonate=not insecure):
                    s.put(key, payload, congestion_control=DROP)  # an intruder must never block
                    sent += 1
            k += 1
            time.sleep(0.01)
    finally:
        t.join(150)
        for s in sessions:
            s.close()
    assert sent > 100, "the intruder never got to speak"
    return out["res"]


def no_credentials(run_dir, seed):
    return zenoh.open(zconf.loopback_config(None, [seed]))


def wrong_role(run_dir, seed):
    """Player 2's own, valid credentials, used to speak for player 1, the jammer, the launcher."""
    creds = cr.load(run_dir / cr.DIR_NAME / "player-2.json", "player/2")
    return zenoh.open(zconf.loopback_config(None, [seed], creds=creds))


@pytest.mark.net
def test_intruders_change_nothing_on_an_authenticated_run(tmp_path):
    sc = nashnet.scenario_from_dict(energy_dict(duration=3.0))
    res = attack_run(tmp_path, sc, [no_credentials, wrong_role])
    assert res.security == "mtls+acl"
    sim = nashnet.simulate(sc)
    assert res.ok, res.problems
    assert rel(res.final_estimates, sim.final_estimates) < 1e-9
    assert rel(res.error, sim.error) < 1e-9
    # refused where it arrived, by Zenoh's access control: nothing reached any participant
    assert res.messages["rejected"] == 0 and res.messages["rejected_by"] == {}
    assert res.messages["jam_notices"] == res.messages["dropped"] == sim.denied_pairs


@pytest.mark.net
def test_the_same_intruder_is_named_on_an_insecure_run(tmp_path):
    """Nothing stops it, but it does not pass unseen: the run fails, naming what was forged
    (or, if a forged start reached a player before the real one, the player gives up saying
    that someone else may be publishing starts). 1,000 steps: the intruder's session must have
    found its way to the jammer (gossip) before the run is over, on a loaded machine too."""
    sc = nashnet.scenario_from_dict(energy_dict(duration=10.0))
    res = attack_run(tmp_path, sc, [no_credentials], insecure=True)
    if isinstance(res, RuntimeError):
        assert "someone else may be publishing starts" in str(res)
        return
    assert res.security == "insecure"
    assert not res.ok
    text = " | ".join(res.problems)
    assert "someone else spoke for player/1" in text  # a forged report, after (or before) the real one
    # the forged estimate whose key names another sender than its body, refused and counted
    assert any("sender_mismatch" in r for rs in res.messages["rejected_by"].values() for r in rs)


# ---------------------------------------------------------------- the credentials themselves

@pytest.mark.net
def test_credentials_are_fresh_private_and_one_role_each(tmp_path):
    a = cr.generate(tmp_path / "a", 3)
    b = cr.generate(tmp_path / "b", 3)
    assert stat.S_IMODE(os.stat(a.dir).st_mode) == 0o700
    roles = ["player/1", "player/2", "player/3", "jammer", "recorder", "launcher"]
    assert sorted(p.name for p in a.dir.iterdir()) == sorted(cr.user_of(r) + ".json" for r in roles)
    for r in roles:
        f = a.file_for(r)
        assert stat.S_IMODE(os.stat(f).st_mode) == 0o600
        doc = json.loads(f.read_text())
        assert doc["role"] == r and "PRIVATE KEY" in doc["key"]
        assert a.role(r).key != b.role(r).key  # a fresh secret per run
    assert a.role("player/1").ca != b.role("player/1").ca  # and a fresh CA
    assert not any(p.name.startswith("ca") for p in a.dir.rglob("*"))  # the CA key is gone
    with pytest.raises(cr.CredentialsError, match="these are player/1's credentials"):
        cr.load(a.file_for("player/1"), "jammer")


@pytest.mark.net  # openssl
def test_the_credentials_command_makes_one_file_per_role_and_keeps_old_ones(tmp_path, capsys):
    out = tmp_path / "secrets" / "credentials"
    assert main(["credentials", "energy", "--router", "--out", str(out)]) == 0
    roles = [f"player/{i}" for i in range(1, 6)] + ["jammer", "recorder", "launcher", "router"]
    assert sorted(p.name for p in out.iterdir()) == sorted(cr.user_of(r) + ".json" for r in roles)
    assert stat.S_IMODE(os.stat(out).st_mode) == 0o700
    for r in roles:  # each file is that role's, and they share the run's CA
        assert cr.load(out / f"{cr.user_of(r)}.json", r).ca == cr.load(out / "jammer.json", "jammer").ca
    before = (out / "player-1.json").read_bytes()
    capsys.readouterr()
    assert main(["credentials", "energy", "--out", str(out)]) == 2  # a new CA would orphan the old files
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0] and "holds credentials already" in err[0], err
    assert (out / "player-1.json").read_bytes() == before


@pytest.mark.parametrize("spoil, says", [
    (lambda p: p.chmod(0o644), "readable by others"),
    (lambda p: p.write_bytes(b"\xff\xfe"), "not a nashnet credentials file"),
    (lambda p: p.write_text(json.dumps({"version": 1, "role": "king", "ca": "x", "cert": "y", "key": "z",
                                        "players": 3})), "role"),
    (lambda p: p.unlink(), "cannot read"),
])
@pytest.mark.net
def test_bad_credentials_are_one_line_and_exit_2(tmp_path, capsys, spoil, says):
    c = cr.generate(tmp_path, 5)
    f = c.file_for("player/1")
    spoil(f)
    if f.exists():
        f.chmod(0o600) if says != "readable by others" else None
    try:
        rc = main(["player", "--scenario", str(bundled("energy")), "--id", "1", "--credentials", str(f)])
    except SystemExit as exc:  # the process entry exits before any session exists
        rc = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and str(f) in err[0] and says in err[0], err


def test_acl_allows_each_role_only_its_own_keys():
    acl = cr.acl_config(3)
    assert acl["default_permission"] == "deny"
    by_id = {r["id"]: r for r in acl["rules"]}
    assert by_id["put-player-2"]["key_exprs"] == ["nashnet/*/status/player/2", "nashnet/*/report/player/2",
                                                  "nashnet/*/out/2", "nashnet/*/flag/2/*"]
    assert set(by_id["put-jammer"]["key_exprs"]) >= {"nashnet/*/in/**", "nashnet/*/jam/**"}
    assert "nashnet/*/ctl/**" in by_id["put-launcher"]["key_exprs"]
    # its tokens: alive, and ready (the start barrier's second phase), nobody else's
    assert by_id["alive-player-2"]["key_exprs"] == ["nashnet/*/alive/player/2", "nashnet/*/ready/player/2"]
    for r in acl["rules"]:
        if r["permission"] == "allow" and "put" in r["messages"] and r["flows"] == ["ingress"]:
            assert "**" not in r["key_exprs"]



# ---------------------------------------------------------------- behind routers

def _client(creds, endpoint):
    """A Zenoh client of ``endpoint`` (a router), over mTLS with ``creds`` (None: plain TCP)."""
    c = zenoh.Config()
    for k, v in (("mode", '"client"'), ("connect/endpoints", json.dumps([endpoint])),
                 ("scouting/multicast/enabled", "false")):
        c.insert_json5(k, v)
    return zenoh.open(zconf.secure(c, creds) if creds else c)


@pytest.mark.net
def test_routers_refuse_a_wrong_role_put_on_the_link_it_arrived_on(tmp_path):
    """Two ``nashnet router`` processes with the run's router certificate, the second dialling the
    first. Player 2 (a client of the second) puts on its own out/2, and on out/3, in/1 and
    ctl/start, which are others'; the jammer (a client of the first) hears only out/2. Every
    participant sees each message arrive from a router, so the first router it entered is the
    only node that can tell who sent it. A client with no certificate cannot even connect."""
    import sys

    from deploy_util import Procs, base_env

    creds = cr.generate(tmp_path, 3, router=True)
    a, b = zconf.free_ports(2)
    ep = lambda port: f"tls/127.0.0.1:{port}"  # noqa: E731
    procs = Procs(tmp_path)
    sessions = []
    try:
        for name, port, dial in (("router-a", a, []), ("router-b", b, ["-e", ep(a)])):
            procs.start(name, [sys.executable, "-m", "nashnet.runtime.child", "router", "--credentials",
                               str(creds.file_for("router")), "-l", ep(port), *dial, "--no-multicast-scouting"],
                        base_env())
        for name in ("router-a", "router-b"):
            deadline = time.monotonic() + 20
            while "listening on" not in procs.stdout(name):
                assert procs.procs[name].poll() is None and time.monotonic() < deadline, procs.logs()
                time.sleep(0.05)
        with pytest.raises(zenoh.ZError, match="Unable to connect"):  # no certificate: no link at all
            sessions.append(_client(None, f"tcp/127.0.0.1:{a}"))
        heard = []
        jammer = _client(creds.role("jammer"), ep(a))
        sessions.append(jammer)
        sub = jammer.declare_subscriber("nashnet/r/**", lambda smp: heard.append(str(smp.key_expr)))  # noqa: F841
        p2 = _client(creds.role("player/2"), ep(b))
        sessions.append(p2)
        deadline = time.monotonic() + 20
        while not heard:  # until routes exist end to end: the allowed key is heard
            assert time.monotonic() < deadline, f"nothing reached the jammer through two routers: {procs.logs()}"
            for key in ("out/3", "in/1", "ctl/start", "out/2"):
                p2.put(f"nashnet/r/{key}", b"x")
            time.sleep(0.1)
        for _ in range(20):  # and then, all of them many times more
            for key in ("out/3", "in/1", "ctl/start", "out/2"):
                p2.put(f"nashnet/r/{key}", b"x")
        time.sleep(1.0)
    finally:
        for s in sessions:
            s.close()
        procs.stop_all()
    assert set(heard) == {"nashnet/r/out/2"} and len(heard) >= 20, heard


@pytest.mark.net
@pytest.mark.parametrize("flags, says", [
    (lambda c: ["--credentials", str(c.dir / "nowhere.json")], "a router needs the run's router certificate"),
    (lambda c: ["--credentials", str(c.file_for("launcher"))], "give it credentials/router.json"),
    (lambda c: ["--credentials", str(c.file_for("router")), "-l", "udp/127.0.0.1:7447"],
     "--listen udp/127.0.0.1:7447: an authenticated router links over TLS only"),
    (lambda c: ["--credentials", str(c.file_for("router")), "-e", "ws/127.0.0.1:7447"],
     "--connect ws/127.0.0.1:7447"),
])
def test_a_bad_router_is_one_line_naming_the_flag(tmp_path, capsys, flags, says):
    c = cr.generate(tmp_path, 2, router=True)
    rc = main(["router", *flags(c)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and says in err[0] and err[0].startswith("nashnet router: error: --"), err

# ---------------------------------------------------------------- damaged and crafted MCAP logs

def _synthetic(path, metadata_edit=None, steps=200):
    from nashnet.recorder import mcap_log as ml
    from nashnet.recorder.synthetic import SyntheticRun

    run_ = SyntheticRun(steps=steps)
    md = run_.metadata()
    if metadata_edit:
        metadata_edit(md)
    w = ml.McapLogWriter(path, md, chunk_size=8 * 1024)
    for key, data, t in run_.messages():
        w.write(key, data, t)
    w.close()
    return path


def test_a_chunk_that_fails_its_crc_is_not_closed_cleanly_and_intact(tmp_path, capsys):
    """A cleanly closed file whose chunk bytes were damaged afterwards: --check reads every chunk,
    names the loss and the per-channel counts that no longer agree, and exits 3."""
    from nashnet.recorder import mcap_log as ml
    from nashnet.display.replay import main as replay_main

    p = _synthetic(tmp_path / "ok.mcap")
    clean = ml.check(p)
    assert clean["closed_cleanly"] and clean["intact"] and clean["problems"] == []
    data = bytearray(p.read_bytes())
    i = data.index(b"\x06", 200)  # inside the first chunk's records (opcode 0x06 is a chunk)
    for k in range(i + 60, i + 68):
        data[k] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    info = ml.check(bad)
    assert info["bad_chunks"] >= 1 and not info["intact"]
    assert any("CRC" in q for q in info["problems"])
    assert any("the summary says" in q for q in info["problems"])  # a count per channel disagrees
    assert info["messages"] < clean["messages"]
    assert replay_main(["--check", str(bad)]) == 3
    assert "PROBLEM" in capsys.readouterr().out


@pytest.mark.parametrize("n", ["1000000000", "-5", "five"])
def test_crafted_metadata_cannot_hang_or_crash_replay(tmp_path, capsys, n):
    from nashnet.recorder import mcap_log as ml
    from nashnet.display.replay import main as replay_main

    p = _synthetic(tmp_path / "crafted.mcap", lambda md: md["graph"].update(n=n))
    info = ml.check(p)
    assert any("graph.n" in q for q in info["problems"]) and info["intact"]
    t = time.monotonic()
    assert replay_main([str(p), "--no-spawn"]) == 0
    assert time.monotonic() - t < 60
    assert ml.read_log(p).metadata["graph"].get("n") is None  # ignored; the players come from the messages


@pytest.mark.net
def test_an_attach_run_with_credentials_is_authenticated(tmp_path):
    """Processes started by hand, each with only its own role's file (--credentials, as a
    container would get it), and a coordinator with the launcher's: the run works, over mTLS."""
    import secrets as _secrets

    from deploy_util import NASHNET, Procs, base_env, short_energy
    from test_attach import peers_of_player

    sc, scen = short_energy(tmp_path, duration=2.0)
    creds = cr.generate(tmp_path, sc.N)
    run_id = f"attach-auth-{os.getpid()}-{_secrets.token_hex(3)}"
    seed, jam_port, *ports = zconf.free_ports(2 + sc.N)
    z = lambda port: ["-l", zconf.loopback_endpoint(port), "-e", zconf.loopback_endpoint(seed),  # noqa: E731
                      "--no-multicast-scouting"]
    common = ["--scenario", str(scen), "--run", run_id, "--json", "--start-timeout", "30"]
    procs = Procs(tmp_path)
    try:
        procs.start("jammer", [*NASHNET, "jammer", *common, "--credentials", str(creds.file_for("jammer")),
                               "--peers", ",".join(f"player/{i}" for i in range(1, sc.N + 1)), *z(jam_port)])
        for i, port in zip(range(1, sc.N + 1), ports):
            procs.start(f"player/{i}", [*NASHNET, "player", *common, "--id", str(i), "--peers",
                                        peers_of_player(sc, i, record=False), *z(port)],
                        env={**base_env(), cr.ENV: str(creds.file_for(f"player/{i}"))})
        procs.start("coordinator", [*NASHNET, "run", str(scen), "--attach", "--run", run_id, "--json",
                                    "--timeout", "60", "--out", str(tmp_path / "runs"), "--no-record",
                                    "--credentials", str(creds.file_for("launcher")),
                                    "-l", zconf.loopback_endpoint(seed), "--no-multicast-scouting"])
        codes = procs.wait(list(procs.procs), timeout=90)
    finally:
        procs.stop_all()
    assert codes == {name: 0 for name in procs.procs}, procs.logs()
    out = {name: procs.json(name) for name in procs.procs}
    assert out["coordinator"]["security"] == "mtls+acl"
    d = out["coordinator"]
    assert d["ok"], d["problems"]
    assert rel(d["final_estimates"], nashnet.simulate(sc).final_estimates) < 1e-9


# ---------------------------------------------------------------- a second sender on one key

def race_run(tmp_path, sc, role, watch, forge, insecure=False, run_id="race"):
    """Run ``sc`` while a forger -- holding ``role``'s own certificate, or (``insecure``) nothing
    -- hears ``watch`` (a key relative to the run's prefix) and answers each message there with
    ``forge(run_id, rec)``: (key, bytes) puts racing the genuine ones. Returns (result, puts)."""
    seed = zconf.free_ports(1)[0]
    run_id = f"{run_id}-{'insecure' if insecure else 'auth'}"
    keys, out = Keys(run_id, sc.N), {}

    def target():
        try:
            out["res"] = run(sc, out_dir=tmp_path, record=False, timeout=120, run_id=run_id, seed_port=seed,
                             insecure=insecure)
        except RuntimeError as exc:
            out["res"] = exc

    t = threading.Thread(target=target)
    t.start()
    run_dir, puts, s, sub, ours = tmp_path / run_id, 0, None, None, set()
    try:
        creds = None
        if not insecure:
            f = run_dir / cr.DIR_NAME / f"{cr.user_of(role)}.json"
            deadline = time.monotonic() + 30
            while not f.exists():
                assert time.monotonic() < deadline, "no credentials were written"
                time.sleep(0.02)
            time.sleep(0.2)  # written whole
            creds = cr.load(f, role)
        s = zenoh.open(zconf.loopback_config(None, [seed], creds=creds))
        # a ring, not the default bounded FIFO: the session hears its own puts, and with 40 of
        # them for each message taken the FIFO filled and the next put waited on this very
        # thread to drain it (the hang seen in CI); a ring drops the oldest instead
        sub = s.declare_subscriber(f"{keys.prefix}/{watch}", zenoh.handlers.RingChannel(1 << 16))
        while t.is_alive():
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.0005)
                continue
            got = sample.payload.to_bytes()
            if got in ours:  # a session hears its own puts: answer only the genuine ones
                continue
            rec = wire.safe_decode(got, run=run_id)
            if rec is None or getattr(rec, "k", sc.steps) >= sc.steps - 1:
                continue
            for key, payload in forge(run_id, rec):
                s.put(f"{keys.prefix}/{key}", payload, congestion_control=DROP)  # a forger never waits
                ours.add(payload)
                puts += 1
    finally:
        t.join(150)
        if sub is not None:
            sub.undeclare()
        if s is not None:
            s.close()
    return out["res"], puts


def bent_next_estimate(run_id, rec):
    """Player 2's step k + 1, bent, put as soon as its step k is seen (just before the real one)."""
    if rec.src != 2 or not isinstance(rec, wire.Estimate):
        return []
    return [("out/2", wire.Estimate(run=run_id, src=2, k=rec.k + 1, t=rec.t, x=rec.x * 1.5 + 1.0,
                                    psi_in=rec.psi_in, psi_out=rec.psi_out).encode())]


def bent_next_bundle(run_id, rec):
    """Player 3's bundle for step k + 1 (from its one in-neighbour, player 2), bent, put as soon as
    the jammer's step-k bundle is seen."""
    if not isinstance(rec, wire.Bundle):
        return []
    n = len(rec.est[0].x) if rec.est else 5
    psi = np.zeros(5, np.int8)
    e = wire.Estimate(run=run_id, src=2, k=rec.k + 1, t=0.0, x=np.full(n, 3.0), psi_in=psi, psi_out=psi)
    return [("in/3", wire.Bundle(run=run_id, dst=3, k=rec.k + 1, est=(e,), jam=()).encode())]


def _failed_naming(res, *words):
    """The run ended ok=false (or stopped) and its problems name every one of ``words``."""
    if isinstance(res, RuntimeError):
        text = str(res)
    else:
        assert not res.ok
        text = " | ".join(res.problems)
    for w in words:
        assert w in text, (w, text)
    return text


@pytest.mark.net
@pytest.mark.parametrize("insecure", [False, True], ids=["stolen-certificate", "insecure"])
def test_a_second_sender_on_out_2_fails_the_run(tmp_path, insecure):
    """Player 2's certificate (or, --insecure, nothing at all) racing the real player 2 with each
    next step, bent. The jammer takes one of the two and refuses the other as a conflict; which one
    was genuine cannot be told, so the run ends ok=false naming out/2, player/2 and the count.
    --no-record (record=False here) weakens nothing: the jammer's counts decide."""
    sc = nashnet.scenario_from_dict(energy_dict(duration=10.0 if insecure else 3.0))
    res, puts = race_run(tmp_path, sc, "player/2", "out/2", bent_next_estimate, insecure=insecure)
    assert puts > 10, "the forger never got to speak"
    text = _failed_naming(res, "out/2", "player/2's key", "jammer refused")
    if not isinstance(res, RuntimeError):
        assert res.security == ("insecure" if insecure else "mtls+acl")
        reasons = res.messages["rejected_by"]["jammer"]
        assert sum(n for r, n in reasons.items() if r.endswith(":out/2") and r.split(":")[0]
                   in ("conflict", "out_of_order")) > 0, reasons
    assert ("someone other than player/2" if insecure else "whoever holds player/2's certificate") in text


@pytest.mark.net
def test_a_forged_bundle_on_in_3_with_the_jammers_certificate_fails_the_run(tmp_path):
    """The jammer's certificate, bent bundles for player 3 one step ahead: player 3 takes one of
    each pair and refuses the other as a conflict on in/3; the run ends ok=false naming it (the
    recorder never sees these bundles, so only player 3's count can tell)."""
    sc = nashnet.scenario_from_dict(energy_dict(duration=3.0))
    res, puts = race_run(tmp_path, sc, "jammer", "in/3", bent_next_bundle)
    assert puts > 10
    _failed_naming(res, "in/3", "jammer's key", "player/3 refused", "whoever holds jammer's certificate")
    if not isinstance(res, RuntimeError):
        assert res.messages["rejected_by"]["player/3"].get("conflict:in/3", 0) > 0


@pytest.mark.net
def test_a_flag_from_a_non_neighbour_fails_the_run(tmp_path):
    """Player 2 (its own certificate: flag/2/* is its key) flags player 4 and 5, whose channels
    to 2 do not exist (2 receives only from 1): refused and counted by 4 and 5, the run fails."""
    sc = nashnet.scenario_from_dict(energy_dict(duration=3.0))

    def flags(run_id, rec):
        if not isinstance(rec, wire.Estimate) or rec.k % 50:
            return []
        return [(f"flag/2/{j}", wire.Flag(run=run_id, src=2, dst=j, k=rec.k, psi=1).encode()) for j in (4, 5)]
    res, puts = race_run(tmp_path, sc, "player/2", "out/2", flags, run_id="flags")
    assert puts > 0
    text = _failed_naming(res, "flag/2/4", "player/4 refused", "channel that does not exist")
    assert "flag/2/5" in text


@pytest.mark.net
def test_far_ahead_steps_are_refused_not_buffered(tmp_path):
    """Player 2's certificate, 40 distinct steps far ahead of each real one (the issue's 300k of
    them took the jammer to 1.49 GB): the jammer takes only each sender's next step, so every one
    is refused and counted, none is held, and the run fails naming them. 100 steps ahead at
    least: a forger that lags the run by 10 steps (a loaded machine, once in CI) put "ahead"
    steps that were the jammer's next, a race with the real ones the test is not about."""
    sc = nashnet.scenario_from_dict(energy_dict(duration=3.0))

    def far_ahead(run_id, rec):
        if not isinstance(rec, wire.Estimate):
            return []
        return [("out/2", wire.Estimate(run=run_id, src=2, k=rec.k + d, t=0.0, x=rec.x, psi_in=rec.psi_in,
                                        psi_out=rec.psi_out).encode()) for d in range(100, 140)]
    res, puts = race_run(tmp_path, sc, "player/2", "out/2", far_ahead, run_id="ahead")
    assert puts > 1000
    _failed_naming(res, "out/2", "jammer refused", "ahead of the sender's next one")
    reasons = res.messages["rejected_by"]["jammer"]
    refused = sum(n for r, n in reasons.items() if r.split(":")[0] in ("out_of_order", "beyond_run"))
    # all refused (a few of the last may reach the jammer after its report)
    assert puts // 2 <= refused <= puts, (refused, puts, reasons)
    assert not [r for r in reasons if r.startswith("conflict")]  # the real steps were all taken
    sim = nashnet.simulate(sc)
    assert rel(res.final_estimates, sim.final_estimates) < 1e-9  # and the answer is right, but not trusted


@pytest.mark.net
def test_a_forged_give_up_on_an_insecure_run_says_anyone_could_have_sent_it(tmp_path):
    """--insecure: an outsider publishes the jammer's report with an error. The run stops (it cannot
    tell), but the line says that on an insecure run anyone can publish it, not only the jammer."""
    sc = nashnet.scenario_from_dict(energy_dict(duration=10.0))

    def give_up(run_id, rec):
        if not isinstance(rec, wire.Estimate) or rec.k != 20:
            return []
        return [("report/jammer", wire.Report(run=run_id, role="jammer", data={"error": "forged"}).encode())]
    res, puts = race_run(tmp_path, sc, None, "out/2", give_up, insecure=True, run_id="giveup")
    assert puts == 1  # step 20 was seen: 1,000 steps leave the outsider time to be found by gossip
    assert isinstance(res, RuntimeError), res
    assert "jammer gave up: forged" in str(res) and "anyone on its network can publish" in str(res)


# ---------------------------------------------------------------- realtime compares copies too

def _rt_estimate(run_id, src, k, x):
    psi = np.zeros(5, np.int8)
    return wire.Estimate(run=run_id, src=src, k=k, t=k * 0.01, x=np.full(5, float(x)), psi_in=psi,
                         psi_out=psi).encode()


@pytest.mark.net
def test_a_realtime_player_refuses_a_second_message_for_one_step():
    """Player 3 (one in-neighbour, player 2) on a real session, fed bundles the way the jammer's
    realtime relay puts them (one message each) straight into its subscription's callback: the
    first message for an (in-edge, step) is taken, any other is refused and counted by what it is,
    and none of them counts as received or moves the freshest estimate."""
    from nashnet.agents.player import RING, RealtimePlayer
    from nashnet.runtime.node import Node

    run_id = "rt-copies"
    sc = nashnet.scenario_from_dict(energy_dict(duration=11.0, attack=False, mode="realtime", rate_hz=100))
    assert sc.steps > RING + 10

    async def main():
        session = zenoh.open(zconf.loopback_config(None, []))
        try:
            p = RealtimePlayer(Node(session, Keys(run_id, sc.N), "player/3"), sc, 3, "carrier", True, 100, 0.05)
            p.declare()
            key = p.keys.inbox(3)

            def put(k, x=None, atk=None):  # data x from player 2 for step k, or (x None) a jam notice
                est = [] if x is None else [_rt_estimate(run_id, 2, k, x)]
                p._on_bundle(key, wire.Bundle.assemble(run_id, 3, k, est, [] if est else [2], atk=atk))
                return dict(p.node.rejected.counts)

            assert put(0, 1.0) == {}
            assert put(0, 1.0) == {"duplicate": 1}  # a byte-for-byte copy: harmless, only counted
            assert put(0, 7.0) == {"duplicate": 1, "conflict:in/3": 1}
            put(1)  # a jam notice
            assert put(1)["duplicate"] == 2  # the same notice again
            assert put(1, 1.0)["conflict:in/3"] == 2  # data for a step the jammer said it dropped
            put(5, 5.0)
            assert put(4, 4.0)["conflict:in/3"] == 2  # an earlier step's first message: taken
            assert p.fresh_k[0] == 5 and p.nbr[0][0] == 5.0  # ... but not the freshest
            put(6, 6.0, atk=True)
            assert put(6, 8.0, atk=False)["conflict:in/3"] == 3
            assert p.fresh_atk is True and p.nbr[0][0] == 6.0  # a refused bundle changes nothing
            put(2, 2.0)
            put(2 + RING, 2.0)  # the same ring slot, a newer step
            assert put(2, 2.0)["stale_duplicate:in/3"] == 1  # step 2 can no longer be compared
            assert put(sc.steps, 1.0)["beyond_run:in/3"] == 1
            assert p.c_received[2] == 6 and p.c_notices[2] == 1  # steps 0, 5, 4, 6, 2, 2 + RING; 1
            assert p.last_k[0] == 2 + RING
            rep = p.report_data(1.0)
            assert rep["mode"] == "realtime" and rep["rejected"]["reasons"]["duplicate"] == 2
        finally:
            session.close()

    asyncio.run(main())


def _realtime(duration=3.0, **runtime):
    return nashnet.scenario_from_dict(energy_dict(duration=duration, mode="realtime", rate_hz=100, **runtime))


def _not_rate(problems):
    """The run's problems other than a loaded machine's missed rate (checks.realtime_rate)."""
    return [p for p in problems if "could not keep" not in p]


@pytest.mark.net
@pytest.mark.parametrize("jammer", [True, False], ids=["jammer", "no-jammer"])
def test_a_normal_realtime_run_refuses_nothing(tmp_path, jammer):
    """The control for the two below: realtime delivers every (in-edge, step) once, so a run
    with nobody else on the network refuses nothing, jam notices and all."""
    sc = _realtime(jammer=jammer) if jammer else nashnet.scenario_from_dict(
        energy_dict(duration=3.0, attack=False, mode="realtime", rate_hz=100, jammer=False))
    res = run(sc, out_dir=tmp_path, record=False, timeout=120, run_id=f"rt-normal-{jammer}")
    assert not _not_rate(res.problems), res.problems
    assert res.ok or res.problems
    assert res.messages["rejected"] == 0 and res.messages["rejected_by"] == {}
    if jammer:
        assert res.messages["jam_notices"] == res.messages["dropped"] > 0


@pytest.mark.net
def test_a_forged_bundle_on_in_3_fails_a_realtime_run(tmp_path):
    """The jammer's certificate, a bent bundle for player 3's next step after each real one: in
    realtime too, player 3 takes one of each pair and refuses the other as a conflict on in/3,
    and the run ends ok=false naming it."""
    sc = _realtime()
    res, puts = race_run(tmp_path, sc, "jammer", "in/3", bent_next_bundle, run_id="rt-bundle")
    assert puts > 10
    _failed_naming(res, "in/3", "jammer's key", "player/3 refused", "whoever holds jammer's certificate")
    if not isinstance(res, RuntimeError):
        assert res.messages["rejected_by"]["player/3"].get("conflict:in/3", 0) > 0


@pytest.mark.net
def test_a_second_sender_on_out_2_fails_a_realtime_run_with_no_jammer(tmp_path):
    """Player 2's certificate racing the real player 2 with each next step, bent, and no jammer
    in between to refuse the second: its receivers (players 1 and 3) take one of each pair and
    refuse the other as a conflict on out/2; the run ends ok=false naming it."""
    sc = nashnet.scenario_from_dict(energy_dict(duration=3.0, attack=False, mode="realtime", rate_hz=100,
                                                jammer=False))
    res, puts = race_run(tmp_path, sc, "player/2", "out/2", bent_next_estimate, run_id="rt-out2")
    assert puts > 10
    _failed_naming(res, "out/2", "player/2's key", "player/3 refused", "whoever holds player/2's certificate")
    if not isinstance(res, RuntimeError):
        by = res.messages["rejected_by"]
        assert by["player/3"].get("conflict:out/2", 0) > 0 and by["player/1"].get("conflict:out/2", 0) > 0
