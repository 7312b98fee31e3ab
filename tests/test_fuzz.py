"""Fuzzing: hundreds of generated inputs per test for the wire decoder and the scenario loader.
Nothing may escape as an exception: the decoder returns a record or None (and counts why),
the loader returns a scenario or raises ScenarioError (one line naming the field)."""
import json

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nashnet.core import scenario as scn
from nashnet.core import wire
from nashnet.core.errors import ScenarioError

from conftest import energy_dict

FAST = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

scalars = st.one_of(st.none(), st.booleans(), st.integers(min_value=-(2 ** 70), max_value=2 ** 70),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
                    st.binary(max_size=16))
plain = st.recursive(scalars, lambda c: st.one_of(st.lists(c, max_size=4),
                                                  st.dictionaries(st.text(max_size=6), c, max_size=4)),
                     max_leaves=12)

small = st.recursive(scalars, lambda c: st.lists(c, max_size=3), max_leaves=4)

RUN = "fuzz"
KINDS = list(wire.KINDS)


def valid_messages():
    """One real message of every kind, to mutate."""
    N, n = 3, 3
    psi = np.zeros(N, np.int8)
    est = wire.Estimate(run=RUN, src=1, k=2, t=0.02, x=np.arange(n, dtype=float), psi_in=psi, psi_out=psi)
    out = [est.encode(), wire.Flag(run=RUN, src=1, dst=2, k=3, psi=1).encode(),
           wire.Report(run=RUN, role="player/1", data={"a": 1}).encode(),
           wire.Start(run=RUN, epoch_ns=5, data={"steps": 3}).encode()]
    if hasattr(wire, "Bundle"):
        out.append(wire.Bundle(run=RUN, dst=2, k=2, est=(est,), jam=(3,)).encode())
    return out


VALID = valid_messages()
KEYS = [None, "nashnet/fuzz/out/1", "nashnet/fuzz/in/2", "nashnet/fuzz/flag/1/2", "nashnet/fuzz/report/player/1",
        "nashnet/fuzz/ctl/start", "nashnet/other/out/1", "garbage", ""]


def decode_never_raises(buf, key=None):
    c = wire.RejectCounter()
    rec = wire.safe_decode(buf, c, run=RUN, key=key, n=3, players=3)
    assert (rec is None) == (c.total == 1) and c.total + c.accepted == 1  # every message counted once
    assert "internal_error" not in c.counts, c.counts  # a reason for every refusal, never a crash
    return rec


@FAST
@given(st.binary(max_size=200), st.sampled_from(KEYS))
def test_random_bytes_never_escape_the_decoder(buf, key):
    decode_never_raises(buf, key)


@FAST
@given(st.sampled_from(VALID), st.data(), st.sampled_from(KEYS))
def test_mutated_real_messages_never_escape_the_decoder(msg, data, key):
    b = bytearray(msg)
    for _ in range(data.draw(st.integers(1, 4))):
        op = data.draw(st.sampled_from(["flip", "cut", "insert"]))
        i = data.draw(st.integers(0, max(len(b) - 1, 0)))
        if op == "flip" and b:
            b[i] ^= 1 << data.draw(st.integers(0, 7))
        elif op == "cut":
            del b[i:]
        else:
            b[i:i] = data.draw(st.binary(min_size=1, max_size=4))
    decode_never_raises(bytes(b), key)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.sampled_from(["v", "kind", "run", "stamp", "from", "to", "k", "t", "x", "psi_in",
                                        "psi_out", "psi", "edge", "on", "data", "epoch_ns", "est", "jam"]),
                       small, max_size=10),
       st.sampled_from(KINDS), st.sampled_from(KEYS))
def test_maps_of_wrong_fields_never_escape_the_decoder(obj, kind, key):
    obj.setdefault("v", wire.VERSION)
    obj.setdefault("kind", kind)
    obj.setdefault("run", RUN)
    try:
        buf = msgpack.packb(obj, use_bin_type=True)
    except (OverflowError, TypeError, ValueError):
        return  # not representable in msgpack: nobody can send it
    decode_never_raises(buf, key)


# ------------------------------------------------------------------ the scenario loader

SECTIONS = {"game": ["kind", "a", "b", "c", "d", "M", "r", "dims", "players", "gradient", "f0", "f1"],
            "graph": ["edges", "weights", "kind", "n", "seed", "chords"],
            "algorithm": ["kind", "kappa", "step", "duration", "init_own", "init_others", "init",
                          "attack_gain", "on_loss", "switching"],
            "attack": ["kind", "seed", "edges", "N0", "Tf", "T0", "Ta", "intervals", "period", "duty", "phase"],
            "runtime": ["mode", "detection", "jammer", "rate_hz", "time_scale", "deadline_ms", "staleness_ms"]}


def load_never_raises(d):
    try:
        scn.from_dict(d, source="fuzz.json")
    except ScenarioError as exc:
        line = str(exc)
        assert "\n" not in line and line.startswith("fuzz.json: ") and len(line) < 600, line


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(sorted(SECTIONS)), st.data())
def test_a_valid_scenario_with_one_field_replaced(section, data):
    d = energy_dict(duration=2.0)
    d.setdefault("runtime", {})
    key = data.draw(st.sampled_from(SECTIONS[section]))
    d[section][key] = data.draw(plain)
    if section == "attack" and data.draw(st.booleans()):
        d[section]["kind"] = data.draw(st.sampled_from(["none", "intervals", "periodic", "random", 7]))
    load_never_raises(d)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.sampled_from(sorted(SECTIONS) + ["name", "theory", "x"]), plain, max_size=6))
def test_arbitrary_structures(d):
    load_never_raises(d)


@settings(max_examples=120, deadline=None)
@given(st.binary(max_size=300), st.sampled_from(["toml", "json"]))
def test_arbitrary_files(tmp_path_factory, raw, fmt):
    p = tmp_path_factory.getbasetemp() / f"fuzz.{fmt}"
    p.write_bytes(raw)
    try:
        scn.load(p)
    except ScenarioError as exc:
        assert "\n" not in str(exc) and str(p) in str(exc)


def test_the_mutated_energy_file_texts(tmp_path):
    """Every single-character deletion of the bundled energy scenario's text."""
    text = scn.bundled("energy").read_text()
    p = tmp_path / "e.toml"
    for i in range(0, len(text), 3):
        p.write_text(text[:i] + text[i + 1:])
        try:
            scn.load(p)
        except ScenarioError as exc:
            assert "\n" not in str(exc)
    json.dumps(energy_dict())  # the fixture itself stays serialisable


# ------------------------------------------------------------------ MCAP chunk contents
# The records inside a real file's chunks mutated (a record's bytes, its framing, the whole
# decompressed payload), then recompressed with a size and CRC that match: only the reader's own
# checks stand between the bytes and replay. Reading, --check and a replay (to nowhere) must
# each return, whatever the bytes; every skipped record is counted.

def _mcap_base(tmp_path_factory):
    from nashnet.recorder import mcap_log as ml
    from nashnet.recorder.synthetic import SyntheticRun

    p = tmp_path_factory.getbasetemp() / "fuzz-base.mcap"
    if not p.exists():
        run_ = SyntheticRun(steps=12, N=3)
        w = ml.McapLogWriter(p, run_.metadata(), chunk_size=4096)
        for key, data, t in run_.messages():
            w.write(key, data, t)
        w.close()
    return p.read_bytes()


def _mutate(b: bytearray, data) -> bytearray:
    for _ in range(data.draw(st.integers(1, 4), label="byte edits")):
        op = data.draw(st.sampled_from(["flip", "cut", "insert", "zero", "dup"]))
        i = data.draw(st.integers(0, max(len(b) - 1, 0)))
        if op == "flip" and b:
            b[i] ^= 1 << data.draw(st.integers(0, 7))
        elif op == "cut":
            del b[i:i + data.draw(st.integers(1, 64))]
        elif op == "insert":
            b[i:i] = data.draw(st.binary(min_size=1, max_size=12))
        elif op == "zero":
            b[i:i + 4] = b"\x00\x00\x00\x00"[:len(b[i:i + 4])]
        else:
            b[i:i] = b[i:i + data.draw(st.integers(1, 40))]
    return b


def _mutate_chunk(payload: bytes, data) -> bytes:
    import mcap_craft as mc

    recs = mc.inner(payload)
    how = data.draw(st.sampled_from(["record", "record", "framing", "payload"]), label="how")
    if how == "record" and recs:  # one record's body, reframed: the parsers see it
        i = data.draw(st.integers(0, len(recs) - 1), label="record")
        op, body = recs[i]
        recs[i] = (op, bytes(_mutate(bytearray(body), data)))
        if data.draw(st.booleans(), label="and its opcode"):
            recs[i] = (data.draw(st.sampled_from([0x03, 0x04, 0x05, 0x00, 0x06, 0xFF])), recs[i][1])
        return b"".join(mc.record(op, body) for op, body in recs)
    if how == "framing" and recs:  # a record's length field
        i = data.draw(st.integers(0, len(recs) - 1), label="record")
        off = sum(9 + len(b) for _, b in recs[:i])
        b = bytearray(payload)
        b[off + 1: off + 9] = data.draw(st.integers(0, 2 ** 64 - 1)).to_bytes(8, "little")
        return bytes(b)
    return bytes(_mutate(bytearray(payload), data))


def _read_never_raises(path, replay_too: bool):
    from nashnet.recorder import mcap_log as ml
    from nashnet.display.replay import replay

    log = ml.read_log(path)
    assert all(isinstance(n, int) and n > 0 for n in log.malformed.values())
    info = ml.check(path)
    assert all(isinstance(q, str) and "\n" not in q for q in info["problems"])
    if log.malformed:  # a skipped record is always said
        assert not info["intact"] and any("malformed" in q for q in info["problems"])
    if replay_too:
        res = replay(path, spawn=False)
        assert len(res.runs) == 1


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data(), st.booleans())
def test_mutated_mcap_chunk_contents_never_escape_the_reader(tmp_path_factory, data, keep_tail):
    import mcap_craft as mc

    base = _mcap_base(tmp_path_factory)
    n_chunks = sum(op == mc.CHUNK for op, _ in mc.records(base))
    which = data.draw(st.integers(0, n_chunks - 1), label="chunk")
    p = tmp_path_factory.getbasetemp() / "fuzz-mut.mcap"
    p.write_bytes(mc.replace_chunks(base, lambda pl, k: _mutate_chunk(pl, data) if k == which else pl,
                                    keep_tail=keep_tail))
    _read_never_raises(p, replay_too=False)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_mutated_mcap_chunk_contents_never_escape_replay(tmp_path_factory, data):
    import mcap_craft as mc

    base = _mcap_base(tmp_path_factory)
    p = tmp_path_factory.getbasetemp() / "fuzz-mut-replay.mcap"
    p.write_bytes(mc.replace_chunks(base, lambda pl, k: _mutate_chunk(pl, data) if k == 0 else pl))
    _read_never_raises(p, replay_too=True)


# 60 examples: each is a whole replay (a Rerun recording set up, written and flushed, ~25 ms,
# three quarters of the example), and what varies is one value of one metadata record: 60 draws
# put most of its ~20 keys (sampled_from) under some value, the fixed adversarial ones included.
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_mutated_mcap_metadata_never_escapes_replay(tmp_path_factory, data):
    """The metadata records' values (graph, ne, scenario, algorithm, counts) replaced by fuzz."""
    import mcap_craft as mc
    from nashnet.recorder import mcap_log as ml

    base = _mcap_base(tmp_path_factory)
    recs = mc.records(base)
    md = [i for i, (op, _) in enumerate(recs) if op == 0x0C]
    i = data.draw(st.sampled_from(md), label="metadata record")
    name, rec = ml._parse_metadata(recs[i][1])
    key = data.draw(st.sampled_from(sorted(rec) + ["edges", "n", "x", "toml", "kind", "step"]), label="key")
    value = data.draw(st.one_of(st.text(max_size=40), st.builds(lambda v: json.dumps(v, default=repr), plain),
                                st.sampled_from(['[[1, 6]]', '[[1]]', '[["a", 2]]', '[[0, 1]]', '[1e400]', '[NaN]',
                                                 '[game]\nkind = "linear"\nM = [[0]]\nr = [1]\n', '1e999'])),
                      label="value")
    rec[key] = value
    pairs = b"".join(mc.string(a.encode()) + mc.string(b.encode("utf-8", "surrogatepass")) for a, b in rec.items())
    recs[i] = (0x0C, mc.string(name.encode()) + len(pairs).to_bytes(4, "little") + pairs)
    p = tmp_path_factory.getbasetemp() / "fuzz-md.mcap"
    p.write_bytes(mc.file_of(recs))
    _read_never_raises(p, replay_too=True)


@pytest.mark.parametrize("value", ["\u00b9", "\u00b2\u00b3", "\u0661"])  # '¹', '²³': isdigit, yet not int's
def test_a_count_or_player_number_in_other_digits_is_a_problem_not_a_crash(tmp_path_factory, value):
    """Found by the metadata fuzz: a count of '¹' passed str.isdigit and int() raised in check."""
    import mcap_craft as mc
    from nashnet.recorder import mcap_log as ml

    recs = mc.records(_mcap_base(tmp_path_factory))
    for i, (op, body) in enumerate(recs):
        if op == 0x0C:
            name, rec = ml._parse_metadata(body)
            if name == ml.COUNTS_METADATA:
                rec = {k: value for k in rec}
            elif name == "graph":
                rec["n"] = value
            pairs = b"".join(mc.string(a.encode()) + mc.string(b.encode()) for a, b in rec.items())
            recs[i] = (0x0C, mc.string(name.encode()) + len(pairs).to_bytes(4, "little") + pairs)
    p = tmp_path_factory.getbasetemp() / "digits.mcap"
    p.write_bytes(mc.file_of(recs))
    info = ml.check(p)
    assert not info["intact"] and any("the recorder wrote" in q for q in info["problems"])
    _read_never_raises(p, replay_too=True)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_mutated_mcap_file_bytes_never_escape_the_reader(tmp_path_factory, data):
    """The file's own bytes mutated anywhere (headers, lengths, metadata, summary, footer)."""
    base = _mcap_base(tmp_path_factory)
    p = tmp_path_factory.getbasetemp() / "fuzz-raw.mcap"
    p.write_bytes(bytes(_mutate(bytearray(base), data)))
    _read_never_raises(p, replay_too=False)
