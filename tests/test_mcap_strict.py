"""Replay is as strict as the writer: crafted MCAP files (a bad UTF-8 topic inside a chunk, short
channel and message records, a truncated chunk, records a chunk may not hold, bad edges in the
metadata, a decompression bomb) are read without a traceback, each bad record skipped and
counted, and ``replay --check`` names what it skipped and exits 3; metadata that disagrees with
the messages it describes (counts, ne, graph.n) is a problem, and replay draws with the NE
solved from the file's scenario, not the metadata's."""
import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

import mcap_craft as mc
from nashnet.core import scenario as scn
from nashnet.recorder import mcap_log as ml
from nashnet.display.replay import main as replay_main
from nashnet.display.replay import replay
from nashnet.recorder.synthetic import SyntheticRun


def synthetic(path, metadata_edit=None, steps=60, run=None, chunk_size=8 * 1024):
    run = run or SyntheticRun(steps=steps)
    md = run.metadata()
    if metadata_edit:
        metadata_edit(md)
    w = ml.McapLogWriter(path, md, chunk_size=chunk_size)
    for key, data, t in run.messages():
        w.write(key, data, t)
    w.close()
    return path


def energy_file(path, metadata_edit=None, steps=80):
    """A file as `nashnet run` of the bundled energy scenario would write it: its scenario text,
    the NE solved from it, its graph; estimates converging to that NE."""
    sc = scn.load(scn.bundled("energy"))
    run = SyntheticRun(steps=steps, N=sc.N, ne=np.asarray(sc.x_star), edges=sc.edge_index())

    def edit(md):
        md["scenario"] = {"toml": scn.bundled("energy").read_text()}
        md.update(ml.run_metadata(ne=[float(v) for v in sc.x_star], n_players=sc.N, edges=sc.edge_index()))
        if metadata_edit:
            metadata_edit(md)

    return synthetic(path, edit, run=run), sc


def edit_first(op_wanted, fn):
    """A chunk edit: the first record with opcode ``op_wanted`` of the first chunk replaced by
    ``fn(body)`` (bytes: the new record's body; None: the record removed)."""
    def edit(payload, k):
        if k:
            return payload
        out, done = [], False
        for op, body in mc.inner(payload):
            if op == op_wanted and not done:
                done = True
                body = fn(body)
                if body is None:
                    continue
            out.append(mc.record(op, body))
        assert done
        return b"".join(out)
    return edit


def bad_utf8_topic(body):
    cid = int.from_bytes(body[:2], "little")
    return mc.channel(cid, b"nashnet/synth/\xff\xfeout/1", b"json", int.from_bytes(body[2:4], "little"))


CRAFTED = {
    "bad UTF-8 topic in a chunk": (edit_first(mc.CHANNEL, bad_utf8_topic), "channel record"),
    "short channel record": (edit_first(mc.CHANNEL, lambda b: b[:5]), "channel record"),
    "channel topic past its record": (edit_first(mc.CHANNEL, lambda b: b[:4] + b"\xff\xff\x00\x00abc"),
                                      "channel record"),
    "short message record": (edit_first(mc.MESSAGE, lambda b: b[:10]), "message record"),
    "short schema record": (edit_first(mc.SCHEMA, lambda b: b[:1]), "schema record"),
    "records cut mid-record": (lambda p, k: p[: len(p) // 2] if k == 0 else p, "chunk record"),
    "opcodes a chunk may not hold": (lambda p, k: b"\x00" * 9 * 5000 + p if k == 0 else p, "chunk record"),
    "a channel redefined": (lambda p, k: p + mc.record(mc.CHANNEL, mc.channel(1, b"nashnet/synth/out/9")) if k == 0
                            else p, "channel record"),
}


@pytest.mark.parametrize("case", sorted(CRAFTED))
def test_a_crafted_chunk_is_read_skipped_and_counted(tmp_path, capsys, case):
    edit, kind = CRAFTED[case]
    good = synthetic(tmp_path / "good.mcap")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(mc.replace_chunks(good.read_bytes(), edit))
    log = ml.read_log(bad)
    assert log.malformed.get(kind, 0) >= 1, log.malformed
    assert log.bad_chunks == 0  # the chunk itself is sound (CRC valid): only the bad record is skipped
    assert 0 < len(log.messages) <= len(ml.read_log(good).messages)
    info = ml.check(bad)
    assert not info["intact"] and any(f"malformed {kind}" in q for q in info["problems"]), info["problems"]
    assert replay_main(["--check", str(bad)]) == 3
    out = capsys.readouterr().out
    assert "PROBLEM: skipped" in out and "Traceback" not in out
    res = replay(bad, spawn=False)  # the same file drawn: no traceback either, and it says so
    assert any(f"malformed {kind}" in q for q in res.runs[0].problems)


def test_a_truncated_chunk_record_and_a_cut_file(tmp_path, capsys):
    good = synthetic(tmp_path / "good.mcap").read_bytes()
    recs = mc.records(good)
    i = next(k for k, (op, _) in enumerate(recs) if op == mc.CHUNK)
    op, body = recs[i]
    # a chunk whose declared record length runs past the chunk's body, and one cut short
    short = body[:len(body) // 2]
    for name, recs2 in {"short body": recs[:i] + [(op, short)] + recs[i + 1:],
                        "short header": recs[:i] + [(op, body[:20])] + recs[i + 1:]}.items():
        p = tmp_path / f"{name.replace(' ', '_')}.mcap"
        p.write_bytes(mc.file_of(recs2))
        info = ml.check(p)
        assert info["bad_chunks"] == 1 and not info["intact"], name
        assert any("chunk at byte" in q for q in info["problems"]), info["problems"]
    for cut in range(9, len(good), max(1, len(good) // 40)):  # the file cut anywhere
        p = tmp_path / "cut.mcap"
        p.write_bytes(good[:cut])
        info = ml.check(p)
        assert not info["closed_cleanly"] or cut == len(good)


@pytest.fixture
def rerun_home(rerun_env, monkeypatch):
    """A temporary HOME for Rerun inside this process (as tests/test_replay.py)."""
    for k in ("HOME", "XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        monkeypatch.setenv(k, rerun_env[k])
    return rerun_env


@pytest.mark.net  # rerun_env runs `rerun analytics disable`
def test_bad_edges_in_the_metadata_do_not_break_save(tmp_path, capsys, rerun_home):
    """`--save` of files whose graph names players beyond N, or whose scenario's edges are not
    pairs: the .rrd is written, the bad edges named and ignored, exit 3."""
    def out_of_range(md):
        md["graph"]["edges"] = json.dumps([[1, 6], [2, 1], [7, 7]])

    def scenario_edges(md):
        del md["graph"]["edges"]
        md["scenario"]["toml"] = '[algorithm]\nkind = "resilient"\nstep = 0.01\n[graph]\nedges = [[1], ["a", 2], [2, 1]]\n'

    for edit in (out_of_range, scenario_edges):
        p = synthetic(tmp_path / f"{edit.__name__}.mcap", edit)
        rrd = tmp_path / f"{edit.__name__}.rrd"
        code = replay_main([str(p), "--save", str(rrd)])
        out = capsys.readouterr()
        assert "Traceback" not in out.err, out.err
        assert rrd.stat().st_size > 0
        if edit is out_of_range:
            assert code == 3 and "graph edges: 2 of 3" in out.out, out.out
        else:  # the scenario's table does not build a graph: replay goes on without it
            assert code == 3 and "not usable" in out.out, out.out


# ---------------------------------------------------------------- metadata against the messages

def test_counts_metadata_is_checked_both_ways(tmp_path, capsys):
    good = synthetic(tmp_path / "good.mcap")
    assert ml.check(good)["intact"]
    data = good.read_bytes()
    recs = mc.records(data)
    # the counts record, as the writer wrote it at close: one topic's count raised by one, and one topic removed
    k = next(i for i, (op, b) in enumerate(recs) if op == 0x0C and b"counts" in b[:12])
    name, counts = ml._parse_metadata(recs[k][1])
    assert name == "counts"
    topic = "nashnet/synth/out/3"
    counts[topic] = str(int(counts[topic]) + 1)
    gone = "nashnet/synth/out/4"
    del counts[gone]
    body = mc.string(b"counts")
    pairs = b"".join(mc.string(a.encode()) + mc.string(b.encode()) for a, b in counts.items())
    body += len(pairs).to_bytes(4, "little") + pairs
    recs[k] = (0x0C, body)
    p = tmp_path / "edited.mcap"
    p.write_bytes(mc.file_of(recs))
    info = ml.check(p)
    assert not info["intact"]
    assert any(q.startswith(f"{topic}: the recorder wrote '{counts[topic]}'") for q in info["problems"]), info["problems"]
    assert any("do not list" in q and gone in q for q in info["problems"])
    assert replay_main(["--check", str(p)]) == 3


def test_doctored_ne_is_a_problem_and_replay_uses_the_scenarios(tmp_path, capsys):
    good, sc = energy_file(tmp_path / "good.mcap")
    info = ml.check(good)
    assert info["intact"], info["problems"]
    assert not any("ne not checked" in n for n in info["notes"])  # it was checked, and it agrees
    base = replay(good, spawn=False).runs[0]
    assert base.problems == [] and base.stats["relative_error"] is not None

    fake = [float(v) * 2 for v in sc.x_star]
    bad, _ = energy_file(tmp_path / "bad.mcap", lambda md: md["ne"].update(x=json.dumps(fake)))
    info = ml.check(bad)
    assert not info["intact"]
    assert any(q.startswith("ne: the metadata says") for q in info["problems"]), info["problems"]
    assert replay_main(["--check", str(bad)]) == 3
    r = replay(bad, spawn=False).runs[0]
    assert r.stats["relative_error"] == base.stats["relative_error"]  # the scenario's NE, not the doctored one
    assert any(q.startswith("ne:") for q in r.problems)
    assert replay_main([str(bad), "--headless"]) == 3

    # graph.n, graph.edges and the algorithm's step and kind against the scenario's
    bad_n, _ = energy_file(tmp_path / "n.mcap", lambda md: md["graph"].update(n="4"))
    assert any(q.startswith("graph.n: the metadata says 4") for q in ml.check(bad_n)["problems"])
    bad_e, _ = energy_file(tmp_path / "e.mcap", lambda md: md["graph"].update(edges=json.dumps([[1, 2], [2, 1]])))
    assert any(q.startswith("graph.edges: the metadata's 2 edges") for q in ml.check(bad_e)["problems"])
    r = replay(bad_e, spawn=False).runs[0]
    assert r.stats["relative_error"] == base.stats["relative_error"] and any("graph.edges" in q for q in r.problems)
    bad_a, _ = energy_file(tmp_path / "a.mcap", lambda md: md["algorithm"].update(step="0.02", kind="baseline"))
    got = ml.check(bad_a)["problems"]
    assert any(q.startswith("algorithm.step: the metadata says '0.02'") for q in got), got
    assert any(q.startswith("algorithm.kind: the metadata says 'baseline'") for q in got), got


def test_a_scenario_with_user_code_is_not_rebuilt(tmp_path, capsys):
    """replay never imports what a file names: a python game's NE is not recomputed (a note)."""
    marker = tmp_path / "imported"
    mod = tmp_path / "evil_mod_strict.py"
    mod.write_text(f"open({str(marker)!r}, 'w').write('x')\ndef g(x, i):\n    return x\n")
    sys.path.insert(0, str(tmp_path))
    try:
        def edit(md):
            md["scenario"]["toml"] = ('[game]\nkind = "python"\ngradient = "evil_mod_strict:g"\nplayers = 5\n'
                                      '[algorithm]\nstep = 0.01\n')
        p = synthetic(tmp_path / "py.mcap", edit)
        info = ml.check(p)
    finally:
        sys.path.remove(str(tmp_path))
    assert not marker.exists()
    assert any("game kind 'python'" in n for n in info["notes"]), info["notes"]


# ---------------------------------------------------------------- decompression bombs

GIB2 = 2 << 30


@pytest.fixture(scope="module")
def bomb_zstd():
    return mc.zeros_zstd(GIB2)


def bomb_file(path, compressed, declared):
    """A small, otherwise sound MCAP whose one chunk is ``compressed`` (2 GiB of zeros)."""
    good = synthetic(path.with_suffix(".good.mcap"), steps=5, chunk_size=1 << 20).read_bytes()
    recs = mc.records(good)
    i = next(k for k, (op, _) in enumerate(recs) if op == mc.CHUNK)
    recs.insert(i, (mc.CHUNK, mc.chunk(b"", compressed=compressed, declared=declared, crc=0)))
    path.write_bytes(mc.file_of(recs))
    return path


@pytest.mark.parametrize("declared", [GIB2, 1 << 20, ml.MAX_CHUNK_BYTES])
def test_a_zstd_bomb_is_refused_per_chunk(tmp_path, bomb_zstd, capsys, declared):
    """2 GiB of zeros in a ~70 KB file: declared as such (refused unread), or declared as 1 MiB
    or as the largest chunk allowed (decompression stops one byte past the declared size; the
    zstd frame's own content size, 2 GiB, is not trusted either). The other chunks are read."""
    p = bomb_file(tmp_path / "bomb.mcap", bomb_zstd, declared)
    assert p.stat().st_size < 200_000
    t = time.monotonic()
    log = ml.read_log(p)
    assert time.monotonic() - t < 60
    assert log.bad_chunks == 1 and log.chunks >= 1 and log.messages
    why = log.chunk_errors[0]
    assert ("declares 2147483648 bytes uncompressed" in why if declared == GIB2
            else f"more than the {declared} bytes it declares" in why), why
    assert replay_main(["--check", str(p)]) == 3
    assert "PROBLEM: chunk at byte" in capsys.readouterr().out


def test_many_honest_chunks_of_zeros_exhaust_the_files_budget(tmp_path):
    """Chunks that each declare their true size, under the per-chunk limit, but together
    inflate a small file far past MAX_RATIO: refused once the file's budget is spent."""
    size = 48 << 20
    comp = mc.zeros_zstd(size)
    import zlib
    crc = zlib.crc32(bytes(size))
    good = synthetic(tmp_path / "g.mcap", steps=5).read_bytes()
    recs = mc.records(good)
    i = next(k for k, (op, _) in enumerate(recs) if op == mc.CHUNK)
    for _ in range(8):
        recs.insert(i, (mc.CHUNK, mc.chunk(b"", compressed=comp, declared=size, crc=crc)))
    p = tmp_path / "many.mcap"
    p.write_bytes(mc.file_of(recs))
    log = ml.McapLogReader(p).read(keep_messages=False)
    assert log.bad_chunks >= 6  # the floor lets one such chunk through, MAX_RATIO x 70 KB no more
    assert "decompression bomb" in log.chunk_errors[0]
    assert log.malformed["chunk record"] >= ml.MAX_MALFORMED_PER_CHUNK  # the one read was zeros: capped


PEAK = r"""
import sys, json
def kb(field):
    for line in open('/proc/self/status'):
        if line.startswith(field):
            return int(line.split()[1])
from nashnet.recorder import mcap_log as ml
from nashnet.display.replay import main
import nashnet.display.replay, rerun  # everything imported before the baseline
base = kb('VmRSS:')
info = ml.check(sys.argv[1])
code = main([sys.argv[1], '--headless'])
print(json.dumps({"base_kb": base, "peak_kb": kb('VmHWM:'), "bad_chunks": info["bad_chunks"], "code": code}))
"""


def tiny_records_file(path):
    """A chunk of the largest size allowed, honest (size and CRC true), holding two million
    22-byte message records on a channel never defined: a reader that listed them would hold
    a quarter GiB of small objects."""
    import zlib

    rec = mc.record(mc.MESSAGE, mc.message(999, b""))
    payload = rec * ((ml.MAX_CHUNK_BYTES - 1) // len(rec))
    good = synthetic(path.with_suffix(".good.mcap"), steps=5).read_bytes()
    recs = mc.records(good)
    i = next(k for k, (op, _) in enumerate(recs) if op == mc.CHUNK)
    recs.insert(i, (mc.CHUNK, mc.chunk(payload, crc=zlib.crc32(payload))))
    path.write_bytes(mc.file_of(recs))
    return path, len(payload) // len(rec)


@pytest.mark.net
@pytest.mark.parametrize("declared", [GIB2, ml.MAX_CHUNK_BYTES, "tiny records"])
def test_the_bomb_leaves_resident_memory_bounded(tmp_path, bomb_zstd, declared):
    """In a fresh process, `check` and a replay of the 2 GiB bomb: the peak resident set grows
    by well under the 2 GiB it would take (the bound: one chunk, MAX_CHUNK_BYTES, and its copy);
    and a chunk of millions of tiny records is read one record at a time."""
    if declared == "tiny records":
        p, n = tiny_records_file(tmp_path / "tiny.mcap")
        assert ml.McapLogReader(p).read(keep_messages=False).orphan_messages == n
    else:
        p = bomb_file(tmp_path / "bomb.mcap", bomb_zstd, declared)
    r = subprocess.run([sys.executable, "-c", PEAK, str(p)], capture_output=True, text=True, timeout=300,
                       env={**os.environ, "RERUN": "0"})
    assert r.returncode == 0, r.stderr[-2000:]
    d = json.loads(r.stdout.strip().splitlines()[-1])
    grown_mib = (d["peak_kb"] - d["base_kb"]) / 1024
    assert d["bad_chunks"] == (0 if declared == "tiny records" else 1) and d["code"] == 3
    assert grown_mib < 3 * ml.MAX_CHUNK_BYTES / (1 << 20), grown_mib
    print(f"declared {declared}: resident set grew {grown_mib:.0f} MiB")


# ---------------------------------------------------------------- tamper-evident records (signing)

def signed_file(path, creds, role="recorder", steps=60):
    run = SyntheticRun(steps=steps)
    w = ml.McapLogWriter(path, run.metadata(), chunk_size=8 * 1024, signer=creds.role(role))
    for key, data, t in run.messages():
        w.write(key, data, t)
    w.close()
    assert w.signature_error is None
    return path


def rewrite_without(src, dst, drop_topic, signature):
    """A forger's file: ``src``'s messages but ``drop_topic``'s, written anew so that the counts,
    the summary and every CRC agree with it (it passes --check), carrying ``src``'s signature."""
    log = ml.read_log(src)
    md = {k: v for k, v in log.metadata.items() if k not in ("counts", "signature")}
    w = ml.McapLogWriter(dst, md, chunk_size=8 * 1024)
    for m in log.messages:
        if m.topic != drop_topic:
            w.write(m.topic, m.data, m.log_time)
    w.close(final_metadata={"signature": signature})
    return dst


def signature_of(path):
    import mcap_craft as mc
    for op, body in mc.records(path.read_bytes()):
        if op == 0x0C:
            name, rec = ml._parse_metadata(body)
            if name == "signature":
                return rec
    return None


@pytest.mark.net  # openssl makes the run's credentials, signs and verifies
def test_a_signed_file_verifies_and_a_doctored_one_does_not(tmp_path, capsys):
    from nashnet.runtime import credentials as cr

    creds = cr.generate(tmp_path / "run", 5)
    p = signed_file(tmp_path / "signed.mcap", creds)
    pin = str(creds.file_for("launcher"))
    assert replay_main(["--check", "--verify", str(p), "--ca", pin]) == 0
    out = capsys.readouterr().out
    assert "signed by the recorder of run synth" in out and "PROBLEM" not in out

    # all of player 3's estimates removed, the counts and the summary made to agree: --check alone
    # found nothing before; the signature names what changed
    forged = rewrite_without(p, tmp_path / "forged.mcap", "nashnet/synth/out/3", signature_of(p))
    assert ml.check(forged)["intact"]
    assert replay_main(["--check", str(forged)]) == 4
    out = capsys.readouterr().out
    assert "SIGNATURE DOES NOT MATCH" in out and "is not the one signed" in out
    assert "nashnet/synth/out/3: signed 60, the file holds 0" in out

    # one count edited in place (same length): the metadata record is not the one signed
    data = bytearray(p.read_bytes())
    i = data.index(b"counts")
    j = data.index(b"60", i)
    data[j:j + 2] = b"59"
    edited = tmp_path / "edited.mcap"
    edited.write_bytes(bytes(data))
    v = __import__("nashnet.recorder.signing", fromlist=["verify"]).verify(edited, ml.check(edited)["channels"])
    assert v.status == "invalid" and any("metadata record at byte" in q and "not the one signed" in q
                                         for q in v.problems), v.problems
    assert replay_main(["--check", str(edited)]) == 4

    # one message removed from a chunk (the chunk rebuilt with a valid CRC)
    import mcap_craft as mc

    def drop_one(payload, k):
        if k:
            return payload
        recs = mc.inner(payload)
        i = next(n for n, (op, _) in enumerate(recs) if op == mc.MESSAGE)
        return b"".join(mc.record(op, b) for n, (op, b) in enumerate(recs) if n != i)
    one = tmp_path / "one.mcap"
    one.write_bytes(mc.replace_chunks(p.read_bytes(), drop_one))
    assert replay_main(["--check", str(one)]) == 4
    out = capsys.readouterr().out
    assert "the chunk record at byte" in out and "not the one signed" in out

    # the same file checked against another run's CA: refused; re-signed by another run's
    # recorder, it is that run's, and the pin says so
    other = cr.generate(tmp_path / "other", 5)
    assert replay_main(["--check", str(p), "--ca", str(other.file_for("launcher"))]) == 4
    assert "is not the run's given with --ca" in capsys.readouterr().out


@pytest.mark.net
def test_only_the_recorders_certificate_signs(tmp_path, capsys):
    from nashnet.runtime import credentials as cr
    from nashnet.recorder import signing

    creds = cr.generate(tmp_path / "run", 5)
    p = signed_file(tmp_path / "by-player.mcap", creds, role="player/2")
    v = signing.verify(p, ml.check(p)["channels"])
    assert v.status == "invalid" and "the certificate is player-2's, not the recorder's" in v.problems


def test_an_unsigned_file_says_so(tmp_path, capsys):
    p = synthetic(tmp_path / "unsigned.mcap")
    assert replay_main(["--check", str(p)]) == 0
    assert "UNSIGNED: no signature record" in capsys.readouterr().out
    assert replay_main(["--check", "--verify", str(p)]) == 4
    cut = tmp_path / "cut.mcap"  # a recorder killed before its close: no signature, and why
    cut.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    assert replay_main(["--check", str(cut)]) == 3
    assert "UNSIGNED: the file was not closed" in capsys.readouterr().out
    assert replay_main(["--check", "--ca", str(p), str(p)]) == 2  # not a CA: one line, before reading
    assert "no CA certificate in it" in capsys.readouterr().err
    assert replay_main(["--check", "--ca", str(tmp_path / "nope.pem"), str(p)]) == 2
    assert "cannot read it (No such file or directory)" in capsys.readouterr().err


@pytest.mark.net
@pytest.mark.slow
@pytest.mark.parametrize("insecure", [False, True])
def test_a_runs_recorder_signs_its_file_unless_insecure(tmp_path, capsys, insecure):
    """`nashnet run` end to end: the recorder signs the MCAP with its run certificate, and the run's
    own credentials pin it; an --insecure run's file is unsigned and --verify says so."""
    import nashnet
    from nashnet.runtime.launcher import run

    from conftest import energy_dict

    sc = nashnet.scenario_from_dict(energy_dict(duration=1.0, attack=False))
    res = run(sc, out_dir=tmp_path, record=True, timeout=120, insecure=insecure)
    assert res.ok, res.problems
    args = ["--check", "--verify", str(res.mcap)]
    if not insecure:
        args += ["--ca", str(tmp_path / res.run / "credentials" / "launcher.json")]
    code = replay_main(args)
    out = capsys.readouterr().out
    if insecure:
        assert code == 4 and "UNSIGNED: no signature record" in out
    else:
        assert code == 0, out
        assert f"signed by the recorder of run {res.run}" in out


@pytest.mark.net
def test_compare_baseline_keeps_each_runs_ca_so_both_records_verify(tmp_path, capsys):
    """`run --compare-baseline`: the baseline's credentials go beside the resilient run's instead
    of over them, so each MCAP is pinned by its own run's CA, and not by the other's."""
    import nashnet
    from nashnet.runtime.launcher import run

    from conftest import energy_dict

    sc = nashnet.scenario_from_dict(energy_dict(duration=0.5, attack=False))
    res = run(sc, out_dir=tmp_path, record=True, timeout=120, compare_baseline=True)
    assert res.ok and res.baseline.ok, (res.problems, res.baseline.problems)
    ca = {"resilient": tmp_path / res.run / "credentials" / "launcher.json",
          "baseline": tmp_path / res.run / "baseline-credentials" / "launcher.json"}
    for law, r in (("resilient", res), ("baseline", res.baseline)):
        assert replay_main(["--check", "--verify", str(r.mcap), "--ca", str(ca[law])]) == 0, capsys.readouterr().out
        assert f"signed by the recorder of run {r.run}" in capsys.readouterr().out
        other = ca["baseline" if law == "resilient" else "resilient"]
        assert replay_main(["--check", "--verify", str(r.mcap), "--ca", str(other)]) == 4, law
        capsys.readouterr()


@pytest.mark.net
def test_no_mutation_of_a_signed_file_verifies(tmp_path_factory):
    """Any byte of a signed file's chunks changed (the chunk's CRC made valid again) and the
    signature no longer verifies; verify never raises."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    import mcap_craft as mc
    from nashnet.recorder import signing
    from nashnet.runtime import credentials as cr

    base = tmp_path_factory.mktemp("signed")
    creds = cr.generate(base / "run", 5)
    good = signed_file(base / "s.mcap", creds, steps=20).read_bytes()
    n = sum(op == mc.CHUNK for op, _ in mc.records(good))

    @settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    @given(st.integers(0, n - 1), st.integers(0, 10 ** 9), st.integers(0, 7))
    def one(which, at, bit):
        def flip(payload, k):
            if k != which:
                return payload
            b = bytearray(payload)
            b[at % len(b)] ^= 1 << bit
            return bytes(b)
        p = base / "m.mcap"
        p.write_bytes(mc.replace_chunks(good, flip))
        v = signing.verify(p, ml.check(p)["channels"])
        assert v.status == "invalid" and v.problems

    one()


def test_without_openssl_the_file_is_closed_unsigned_and_says_why(tmp_path, monkeypatch, capsys):
    from types import SimpleNamespace

    monkeypatch.setenv("PATH", str(tmp_path))  # no openssl on it
    run = SyntheticRun(steps=5)
    w = ml.McapLogWriter(tmp_path / "s.mcap", run.metadata(), signer=SimpleNamespace(cert="C", key="K", ca="A"))
    for key, data, t in run.messages():
        w.write(key, data, t)
    w.close()
    assert "openssl: not found" in w.signature_error
    info = ml.check(tmp_path / "s.mcap")
    assert info["closed_cleanly"] and info["intact"] and "signature" not in info["metadata"]


def test_check_json_is_on_stdout_through_the_cli(tmp_path, capsys):
    """`nashnet replay --check --json`: the CLI points sys.stdout at stderr under --json; the one
    JSON object still goes to the real stdout (it went to stderr)."""
    from nashnet.cli import main

    p = synthetic(tmp_path / "j.mcap")
    assert main(["replay", "--check", "--json", str(p)]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["intact"] and d["signature"]["status"] == "unsigned"
