"""Wire format v1 (nashnet.core.wire) and key layout (nashnet.core.keys)."""

from __future__ import annotations

import json
import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nashnet.core import keys as K
from nashnet.core import wire as W
from nashnet.core.keys import KeyParseError, Keys, parse_key
from nashnet.core.wire import (AttackEvent, Bundle, Estimate, Flag, RejectCounter, Report, Start,
                               Status, Tap, WireError, decode, safe_decode)

RUN = "test-run_1"
KS = Keys(RUN)
N = 5


def est(**kw) -> Estimate:
    base = dict(run=RUN, src=3, k=7, t=0.07, x=np.linspace(-1, 1, N), psi_in=np.array([0, 1, 0, 0, 0], np.int8),
                psi_out=np.array([0, 0, 0, -1, 0], np.int8), stamp=123456789)
    base.update(kw)
    return Estimate(**base)


def samples() -> list[tuple[object, str]]:
    """One valid record of every kind, with a key it may arrive on."""
    return [
        (est(), KS.out(3)),
        (Bundle(RUN, dst=1, k=7, est=(est(),), jam=(2,), stamp=1), KS.inbox(1)),
        (Bundle(RUN, dst=1, k=7, jam=(3,), stamp=1), KS.inbox(1)),
        (Flag(RUN, src=1, dst=3, k=7, psi=1, stamp=2), KS.flag(1, 3)),
        (AttackEvent(RUN, edge=(1, 3), on=True, k=7, t=0.07, stamp=3), KS.jam(1, 3)),
        (Status(RUN, role="player/2", k=7, t=0.07, data={"err": 0.5, "n": [1, 2], "d": {"a": None}}, stamp=4),
         KS.status("player/2")),
        (Report(RUN, role="jammer", data={"dropped": 12, "edges": [[1, 2]]}, stamp=5), KS.report("jammer")),
        (Start(RUN, epoch_ns=1_700_000_000_000_000_000, data={"scenario": "x", "blob": b"\x00"}, stamp=6),
         KS.start()),
        (Tap(RUN, seq=3, items=(("out/3", 10, est().encode()), ("in/1", 11, b"\x93garbage is kept")), stamp=7),
         KS.tap()),
    ]


def raw(rec) -> dict:
    return msgpack.unpackb(rec.encode())


def pack(d: dict) -> bytes:
    return msgpack.packb(d)


def reason(buf, **kw) -> str:
    with pytest.raises(WireError) as ei:
        decode(buf, **kw)
    return ei.value.reason


# ------------------------------------------------------------------ round trips
@pytest.mark.parametrize("rec,key", samples(), ids=lambda v: getattr(v, "KIND", "key"))
def test_round_trip(rec, key):
    buf = rec.encode()
    assert type(buf) is bytes
    assert decode(buf) == rec
    assert decode(buf, run=RUN, key=key, n=N, players=N) == rec
    assert type(rec).decode(msgpack.unpackb(buf)) == rec  # the class's own decode mirrors encode
    assert decode(rec.encode()).encode() == buf  # stable bytes
    assert W.encode(rec) == buf


def test_estimate_arrays():
    e = decode(est().encode())
    assert e.x.dtype == np.dtype("<f8") and e.psi_in.dtype == np.int8 and e.psi_out.dtype == np.int8
    assert e.x.tolist() == np.linspace(-1, 1, N).tolist()
    assert e.psi_in.tolist() == [0, 1, 0, 0, 0] and e.psi_out.tolist() == [0, 0, 0, -1, 0]
    assert not e.x.flags.writeable  # read-only views of the received bytes
    # the x bytes are little-endian float64 on the wire
    assert raw(e)["x"] == np.linspace(-1, 1, N).astype("<f8").tobytes()
    # lists, numpy ints and other dtypes are accepted when encoding
    e2 = Estimate(RUN, np.int64(3), np.int32(7), np.float32(0.5), [1, 2, 3], [0, 1, 0], (0, 0, -1), stamp=1)
    d2 = decode(e2.encode())
    assert d2.x.tolist() == [1.0, 2.0, 3.0] and d2.t == 0.5 and d2.k == 7 and d2.src == 3
    assert e2.sender == 3 and d2 == e2


def test_frozen_and_defaults():
    e = est()
    with pytest.raises(AttributeError):
        e.k = 3  # type: ignore[misc]
    s = Status(RUN, "launcher", 0, 0.0)
    assert s.data == {} and s.stamp > 1_600_000_000_000_000_000
    assert Flag(RUN, 1, 2, 0, 0).sender == 1 and Start(RUN, 0).sender is None


def test_envelope_on_wire():
    for rec, _ in samples():
        d = raw(rec)
        assert d["v"] == 1 and d["kind"] == rec.KIND and d["run"] == RUN and type(d["stamp"]) is int
        assert set(d) == set(type(rec)._FIELDS)


def test_data_numpy_values_are_made_plain():
    s = Status(RUN, "recorder", 1, 0.1, data={"a": np.arange(3), "b": np.float64(0.5), "c": (1, np.int8(2)),
                                             "d": np.bool_(True)})
    assert decode(s.encode()).data == {"a": [0, 1, 2], "b": 0.5, "c": [1, 2], "d": True}
    with pytest.raises(TypeError):
        Status(RUN, "recorder", 1, 0.1, data={"a": object()}).encode()


# ------------------------------------------------------------------ rejections
def mutate(rec, **changes) -> bytes:
    d = raw(rec)
    for k, v in changes.items():
        if v is _DEL:
            del d[k]
        else:
            d[k] = v
    return pack(d)


_DEL = object()
EST = est()
TAP = Tap(RUN, 0, (("out/3", 1, EST.encode()),))
F64 = np.dtype("<f8")


@pytest.mark.parametrize("buf,kw,expected", [
    (b"\xc1", {}, "bad_msgpack"),                             # never-used byte
    (b"\x92\x01", {}, "bad_msgpack"),                         # truncated array
    (EST.encode() + b"\x00", {}, "bad_msgpack"),              # trailing data
    (pack({"v": 1, "kind": "est", "r\xffn": 1})[:-3] + b"\xa1\xff\x01", {}, "bad_msgpack"),  # bad utf-8
    (pack([1, 2, 3]), {}, "not_map"),
    (pack(1), {}, "not_map"),
    (mutate(EST, v=2), {}, "bad_version"),
    (mutate(EST, v=True), {}, "bad_version"),                 # bool is not int
    (mutate(EST, v=_DEL), {}, "bad_version"),
    (mutate(EST, v=1.0), {}, "bad_version"),
    (mutate(EST, kind="nope"), {}, "unknown_kind"),
    (mutate(EST, kind=3), {}, "unknown_kind"),
    (mutate(EST, kind=_DEL), {}, "missing_field:kind"),
    (mutate(EST, x=_DEL), {}, "missing_field:x"),
    (mutate(EST, psi_out=_DEL), {}, "missing_field:psi_out"),
    (mutate(EST, extra=1), {}, "extra_field"),
    (mutate(EST, run="other"), {"run": RUN}, "wrong_run"),
    (mutate(EST, run="bad run!"), {}, "bad_field:run"),
    (mutate(EST, run="x" * 65), {}, "bad_field:run"),
    (mutate(EST, run=b"bytes"), {}, "bad_field:run"),
    (mutate(EST, stamp=-1), {}, "bad_field:stamp"),
    (mutate(EST, stamp=1.5), {}, "bad_field:stamp"),
    (mutate(EST, **{"from": True}), {}, "bad_field:from"),     # bool is not int
    (mutate(EST, **{"from": 0}), {}, "bad_field:from"),
    (mutate(EST, **{"from": 6}), {"players": 5}, "bad_field:from"),
    (mutate(EST, **{"from": "3"}), {}, "bad_field:from"),
    (mutate(EST, k=-1), {}, "bad_field:k"),
    (mutate(EST, k=False), {}, "bad_field:k"),
    (mutate(EST, k=1.0), {}, "bad_field:k"),
    (mutate(EST, t=1), {}, "bad_field:t"),                     # int is not float
    (mutate(EST, t=float("nan")), {}, "non_finite:t"),
    (mutate(EST, t=float("inf")), {}, "non_finite:t"),
    (mutate(EST, x=b"\x00" * 39), {}, "bad_field:x"),          # not a multiple of 8
    (mutate(EST, x=b""), {}, "bad_field:x"),
    (mutate(EST, x=[1.0, 2.0]), {}, "bad_field:x"),
    (mutate(EST, x="abcdefgh"), {}, "bad_field:x"),
    (mutate(EST, x=np.zeros(4).tobytes()), {"n": 5}, "bad_length:x"),
    (mutate(EST, x=np.array([0, np.nan, 0, 0, 0], F64).tobytes()), {}, "non_finite:x"),
    (mutate(EST, x=np.array([0, 0, 0, 0, -np.inf], F64).tobytes()), {}, "non_finite:x"),
    (mutate(EST, x=np.r_[np.zeros(99), np.inf].astype(F64).tobytes()), {}, "non_finite:x"),  # numpy path
    (mutate(EST, psi_in=b"\x00\x02\x00\x00\x00"), {}, "bad_field:psi_in"),
    (mutate(EST, psi_in=b"\x00\xff\x00\x00\x00"), {}, "bad_field:psi_in"),  # -1 not allowed in psi_in
    (mutate(EST, psi_in=b""), {}, "bad_field:psi_in"),
    (mutate(EST, psi_in=[0, 0, 0, 0, 0]), {}, "bad_field:psi_in"),
    (mutate(EST, psi_out=b"\x00\x01\x00\x00\x00"), {}, "bad_field:psi_out"),  # +1 not allowed in psi_out
    (mutate(EST, psi_in=b"\x00" * 4, psi_out=b"\x00" * 4), {"players": 5}, "bad_length:psi_in"),
    (mutate(EST, psi_out=b"\x00" * 4), {}, "bad_length:psi_out"),
    (EST.encode(), {"key": KS.out(2)}, "sender_mismatch"),
    (EST.encode(), {"key": KS.inbox(3)}, "wrong_key"),  # in/<i> carries bundles only
    (EST.encode(), {"key_sender": 2}, "sender_mismatch"),
    (EST.encode(), {"key": KS.flag(1, 3)}, "wrong_key"),
    (EST.encode(), {"key": KS.alive("player/3")}, "wrong_key"),
    (EST.encode(), {"key": Keys("other").out(3)}, "wrong_run"),
    (EST.encode(), {"key": "nashnet/" + RUN + "/out/03"}, "bad_key"),
    (EST.encode(), {"key": "elsewhere/x"}, "bad_key"),
    (EST.encode(), {"key": KS.all()}, "bad_key"),
    (Bundle(RUN, 1, 7, (EST,)).encode(), {"key": KS.inbox(2)}, "sender_mismatch"),
    (Bundle(RUN, 3, 7, (EST,)).encode(), {}, "bad_field:est"),  # a sender cannot be its own receiver
    (Bundle(RUN, 1, 8, (EST,)).encode(), {}, "bad_field:est"),  # another step than the bundle's
    (Bundle(RUN, 1, 7, (EST, EST)).encode(), {}, "bad_field:est"),  # a sender twice
    (Bundle(RUN, 1, 7, (EST,), (3,)).encode(), {}, "bad_field:jam"),  # both delivered and jammed
    (Bundle(RUN, 1, 7, (), (1,)).encode(), {}, "bad_field:jam"),
    (Bundle(RUN, 1, 7, (), (0,)).encode(), {}, "bad_field:jam"),
    (Bundle(RUN, 1, 7, (), ()).encode(), {}, "bad_field:est"),  # empty
    (Bundle(RUN, 1, 7, (), (9,)).encode(), {"players": 5}, "bad_field:jam"),
    (mutate(Bundle(RUN, 1, 7, (), (2,)), jam=[True]), {}, "bad_field:jam"),
    (mutate(Bundle(RUN, 1, 7, (), (2,)), est={}), {}, "bad_field:est"),
    (mutate(Bundle(RUN, 1, 7, (), (2,)), est=[{"v": 1}]), {}, "missing_field:kind"),
    (Bundle(RUN, 1, 7, (est(run="other"),)).encode(), {}, "wrong_run"),
    (Bundle(RUN, 1, 7, (est(x=np.array([np.nan] * N)),)).encode(), {}, "non_finite:x"),
    (Flag(RUN, 1, 3, 0, 1).encode(), {"key": KS.flag(3, 1)}, "sender_mismatch"),
    (Flag(RUN, 1, 3, 0, 2).encode(), {}, "bad_field:psi"),
    (Flag(RUN, 1, 3, 0, -1).encode(), {}, "bad_field:psi"),
    (mutate(Flag(RUN, 1, 3, 0, 1), psi=True), {}, "bad_field:psi"),
    (AttackEvent(RUN, (1, 3), True, 0, 0.0).encode(), {"key": KS.jam(3, 1)}, "sender_mismatch"),
    (mutate(AttackEvent(RUN, (1, 3), True, 0, 0.0), on=1), {}, "bad_field:on"),
    (mutate(AttackEvent(RUN, (1, 3), True, 0, 0.0), edge=[1, 3, 4]), {}, "bad_field:edge"),
    (mutate(AttackEvent(RUN, (1, 3), True, 0, 0.0), edge=[1, True]), {}, "bad_field:edge"),
    (mutate(AttackEvent(RUN, (1, 3), True, 0, 0.0), edge=[2, 2]), {}, "bad_field:edge"),
    (mutate(AttackEvent(RUN, (1, 3), True, 0, 0.0), edge=[1, 9]), {"players": 5}, "bad_field:edge"),
    (Status(RUN, "jammer", 0, 0.0).encode(), {"key": KS.status("recorder")}, "sender_mismatch"),
    (Status(RUN, "jammer", 0, 0.0).encode(), {"key": KS.report("jammer")}, "wrong_key"),
    (mutate(Status(RUN, "jammer", 0, 0.0), **{"from": "king"}), {}, "bad_field:from"),
    (mutate(Status(RUN, "jammer", 0, 0.0), **{"from": "player/7"}), {"players": 5}, "bad_field:from"),
    (mutate(Status(RUN, "jammer", 0, 0.0), data=[1]), {}, "bad_field:data"),
    (mutate(Status(RUN, "jammer", 0, 0.0), data={"a": msgpack.ExtType(5, b"x")}), {}, "bad_field:data"),
    (mutate(Report(RUN, "jammer"), data={"a": [[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[1]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]}),
     {}, "bad_field:data"),
    (mutate(Start(RUN, 0), epoch_ns=-5), {}, "bad_field:epoch_ns"),
    (TAP.encode(), {"key": "nashnet/" + RUN + "/tap/player/1"}, "bad_key"),  # only the jammer taps
    (TAP.encode(), {"key": KS.out(3)}, "wrong_key"),
    (mutate(TAP, items=[]), {}, "bad_field:items"),
    (mutate(TAP, items={}), {}, "bad_field:items"),
    (mutate(TAP, items=[["out/1", 1]]), {}, "bad_field:items"),
    (mutate(TAP, items=[["out/1", 1, b"x", 0]]), {}, "bad_field:items"),
    (mutate(TAP, items=[["flag/1/2", 1, b"x"]]), {}, "bad_field:items"),  # out and in only
    (mutate(TAP, items=[["out/*", 1, b"x"]]), {}, "bad_field:items"),  # a concrete key
    (mutate(TAP, items=[["out/1/2", 1, b"x"]]), {}, "bad_field:items"),
    (mutate(TAP, items=[["out/1", -1, b"x"]]), {}, "bad_field:items"),
    (mutate(TAP, items=[["out/1", True, b"x"]]), {}, "bad_field:items"),
    (mutate(TAP, items=[["out/1", 1, "x"]]), {}, "bad_field:items"),  # bytes, not str
    (mutate(TAP, seq=-1), {}, "bad_field:seq"),
    (mutate(TAP, seq=_DEL), {}, "missing_field:seq"),
    ("not bytes", {}, "not_bytes"),
    (None, {}, "not_bytes"),
])
def test_rejections(buf, kw, expected):
    assert reason(buf, **kw) == expected
    assert expected in W.REASONS
    c = RejectCounter()
    assert safe_decode(buf, c, **kw) is None
    assert c[expected] == 1 and c.total == 1 and c.accepted == 0


def test_nonstr_map_keys_rejected():
    # msgpack with an int map key: msgpack's strict_map_key refuses it
    assert reason(b"\x81\x01\x01") == "bad_msgpack"
    d = raw(EST)
    d[b"bin"] = 1  # bytes keys are allowed by msgpack but are extra fields here
    assert reason(pack(d)) == "extra_field"


def test_class_decode_is_strict_too():
    with pytest.raises(WireError) as ei:
        Flag.decode(raw(EST))
    assert ei.value.reason == "wrong_kind"
    with pytest.raises(WireError) as ei:
        Estimate.decode([1])
    assert ei.value.reason == "not_map"


def test_counter():
    c = RejectCounter()
    good = EST.encode()
    for buf in (good, b"\xc1", b"\xc1", mutate(EST, k=-1), good):
        safe_decode(buf, c, run=RUN)
    assert c.total == 3 and c.accepted == 2 and len(c) == 3
    assert c["bad_msgpack"] == 2 and c["bad_field:k"] == 1 and c["nothing"] == 0
    assert c.by_category() == {"bad_msgpack": 2, "bad_field": 1}
    assert c.as_dict() == {"total": 3, "accepted": 2, "reasons": {"bad_field:k": 1, "bad_msgpack": 2}}
    json.dumps(c.as_dict())
    # a bad expectation is a bug in the caller, still never raised into the loop
    assert safe_decode(good, c, bogus=1) is None and c["internal_error"] == 1
    assert safe_decode(good) == EST  # counter optional


def test_schema():
    assert W.SCHEMA_NAME == "nashnet.wire.v1" and W.SCHEMA["title"] == W.SCHEMA_NAME
    json.loads(W.schema_json())
    defs = W.SCHEMA["$defs"]
    assert set(defs) == set(W.KINDS)
    for kind, cls in W.KINDS.items():
        assert defs[kind]["required"] == list(cls._FIELDS)
        assert defs[kind]["additionalProperties"] is False
        assert defs[kind]["properties"]["kind"] == {"const": kind}


# ------------------------------------------------------------------ fuzz
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=300))
def test_fuzz_arbitrary_bytes(buf):
    try:
        decode(buf, run=RUN, key=KS.out(3), n=N, players=N)
    except WireError:
        pass
    c = RejectCounter()
    safe_decode(buf, c)
    assert c.total + c.accepted == 1


VALID = [rec.encode() for rec, _ in samples()]


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(VALID), st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), min_size=1,
                                         max_size=4),
       st.integers(0, 3))
def test_fuzz_mutated_bytes(buf, flips, cut):
    b = bytearray(buf)
    for pos, val in flips:
        b[pos % len(b)] = val
    if cut:
        b = b[: len(b) - cut]
    try:
        decode(bytes(b))
    except WireError:
        pass
    c = RejectCounter()
    r = safe_decode(bytes(b), c, run=RUN, n=N, players=N)
    assert (r is None) == (c.total == 1)


plain = st.recursive(
    st.none() | st.booleans() | st.integers(-2**63, 2**64 - 1) | st.floats() | st.text(max_size=8)
    | st.binary(max_size=16),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3),
    max_leaves=8,
)


@settings(max_examples=200, deadline=None)
@given(st.sampled_from([raw(rec) for rec, _ in samples()]), st.data())
def test_fuzz_mutated_fields(obj, data):
    d = dict(obj)
    names = sorted(d)
    op = data.draw(st.sampled_from(["replace", "delete", "add"]))
    if op == "replace":
        d[data.draw(st.sampled_from(names))] = data.draw(plain)
    elif op == "delete":
        del d[data.draw(st.sampled_from(names))]
    else:
        d[data.draw(st.text(max_size=6))] = data.draw(plain)
    buf = msgpack.packb(d)
    try:
        rec = decode(buf, run=RUN, n=N, players=N)
    except WireError as e:
        assert e.reason in W.REASONS
    else:  # a mutation that happens to be valid must still round-trip (as bytes: NaN != NaN in data)
        assert decode(rec.encode()).encode() == rec.encode()
        if rec.KIND == "est":
            assert all(math.isfinite(v) for v in rec.x)


# ------------------------------------------------------------------ keys
def test_keys_layout():
    k = Keys("r1")
    assert k.out(2) == "nashnet/r1/out/2"
    assert k.inbox(2) == "nashnet/r1/in/2"
    assert k.flag(2, 1) == "nashnet/r1/flag/2/1"
    assert k.jam(2, 1) == "nashnet/r1/jam/2/1"
    assert k.alive("player/4") == "nashnet/r1/alive/player/4"
    assert k.status("jammer") == "nashnet/r1/status/jammer"
    assert k.report("recorder") == "nashnet/r1/report/recorder"
    assert k.start() == "nashnet/r1/ctl/start"
    assert k.tap() == "nashnet/r1/tap/jammer"
    assert k.all() == "nashnet/r1/**"
    # a tap-fed recorder hears every key kind but the hot two
    assert k.ready("player/4") == "nashnet/r1/ready/player/4" and k.ready_any() == "nashnet/r1/ready/**"
    # liveliness tokens (alive, ready) are no messages: the recorder does not subscribe to them
    assert sorted(c.split("/")[2] for c in k.cold()) == sorted(set(K.KEY_KINDS) - {"out", "in", "alive", "ready", "start"}
                                                                | {"ctl"})
    assert k.flags_to(1) == "nashnet/r1/flag/*/1"
    assert k.out_any() == "nashnet/r1/out/*" and k.alive_any() == "nashnet/r1/alive/**"


def test_keys_parse_round_trip():
    k = Keys("r1")
    cases = [
        (k.out(2), ("out", {"j": 2})),
        (k.inbox(2), ("in", {"i": 2})),
        (k.tap(), ("tap", {"role": "jammer"})),
        (k.flag(3, 10), ("flag", {"i": 3, "j": 10})),
        (k.jam(2, 1), ("jam", {"i": 2, "j": 1})),
        (k.alive("player/4"), ("alive", {"role": "player/4"})),
        (k.status("launcher"), ("status", {"role": "launcher"})),
        (k.report("player/1"), ("report", {"role": "player/1"})),
        (k.start(), ("start", {})),
    ]
    for key, expected in cases:
        assert k.parse(key) == expected
        assert parse_key(key) == ("r1",) + expected
    k.parse(k.out(2))[1]["j"] = 99  # the parse cache is not shared with callers
    assert k.parse(k.out(2)) == ("out", {"j": 2})


@pytest.mark.parametrize("key", [
    "nashnet/r1/out/0", "nashnet/r1/out/01", "nashnet/r1/out/x", "nashnet/r1/out/1/2", "nashnet/r1/in/2/1",
    "nashnet/r1/in/02", "nashnet/r1/flag/a/1", "nashnet/r1/alive/player/0", "nashnet/r1/alive/king",
    "nashnet/r1/ctl/stop", "nashnet/r1/**", "nashnet/r1/out/*", "nashnet/bad run/out/1", "other/r1/out/1",
    "nashnet/r1", "", "nashnet/r1/status/", "nashnet/r1/status/player/2/3",
])
def test_keys_parse_rejects(key):
    with pytest.raises(KeyParseError):
        Keys("r1").parse(key)


def test_keys_bound_checks():
    k = Keys("r1", n=3)
    assert k.out(3).endswith("/3")
    for bad in (lambda: k.out(4), lambda: k.out(0), lambda: k.out(True), lambda: k.inbox(4), lambda: k.flag(1, 1),
                lambda: k.alive("player/4"), lambda: k.status("nobody"), lambda: k.out(1.0)):
        with pytest.raises(ValueError):
            bad()
    with pytest.raises(KeyParseError):
        k.parse("nashnet/r1/out/4")
    with pytest.raises(KeyParseError):
        k.parse("nashnet/r1/alive/player/4")
    with pytest.raises(KeyParseError):
        k.parse("nashnet/r2/out/1")  # another run


def test_run_ids():
    for good in ("a", "A-b_9", "x" * 64):
        assert K.valid_run(good) and Keys(good).run == good
    for bad in ("", "x" * 65, "a/b", "a b", "é", "a*", 5, None):
        assert not K.valid_run(bad)
        with pytest.raises(ValueError):
            Keys(bad)  # type: ignore[arg-type]
    a, b = K.new_run_id(), K.new_run_id()
    assert K.valid_run(a) and a != b


def test_roles():
    assert K.player_role(3) == "player/3"
    assert K.parse_role("player/12") == ("player", 12) and K.parse_role("jammer") == ("jammer", None)
    for bad in ("player/0", "player/01", "player/", "player", "Jammer", "", None, "player/1/2"):
        assert not K.valid_role(bad)
