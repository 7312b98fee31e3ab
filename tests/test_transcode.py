"""The MCAP's JSON of a bundle, with and without the optional ``atk`` (global switching): the
JSON gives back the wire bytes exactly, on the fast path (a run seen before) and the general one."""
from __future__ import annotations

import json

import numpy as np
import pytest

from nashnet.core import wire
from nashnet.recorder import transcode


def _bundle(run: str, k: int, atk):
    est = [wire.Estimate(run=run, src=j, k=k, t=k * 0.01, x=np.array([1.5 * j, -2.0]),
                         psi_in=bytes(4), psi_out=bytes(4)).encode() for j in (1, 3)]
    return wire.Bundle.assemble(run, 2, k, est, [4], stamp=1_800_000_000_000_000_000 + k, atk=atk), est


@pytest.mark.parametrize("atk", [None, True, False])
def test_a_bundle_round_trips_through_json_with_or_without_atk(atk):
    run = f"tc-{atk}"
    for k in (0, 1, 300, 70_000):  # the first takes the general path, the others the fast one
        data, est = _bundle(run, k, atk)
        for e in est:  # the recorder has converted the estimates on out/* first
            assert transcode.to_json("est", e) is not None
        js = transcode.to_json("bundle", data)
        assert js is not None, (atk, k)
        obj = json.loads(js)
        assert obj.get("atk") == atk and obj["k"] == k and obj["jam"] == [4]
        assert ("atk" in obj) == (atk is not None)
        assert transcode.to_msgpack("bundle", js) == data
        assert wire.decode(data).atk == atk


def test_a_bundle_with_a_bad_atk_is_not_json():
    run = "tc-bad"
    data, est = _bundle(run, 5, True)
    bad = data.replace(b"\xa3atk\xc3", b"\xa3atk\x01")  # atk = 1, not a bool
    assert transcode.to_json("bundle", bad) is None


def _est(run: str, j: int, k: int, x, psi_in=bytes(3), psi_out=bytes(3), stamp=1_800_000_000_000_000_000):
    return wire.Estimate(run=run, src=j, k=k, t=k * 0.001, x=np.asarray(x, float), psi_in=psi_in,
                         psi_out=psi_out, stamp=stamp).encode()


def _general(kind: str, data: bytes):
    """to_json with the byte-level readers out of the way: the general path's answer."""
    saved = transcode._est_fast, transcode._bundle_str
    transcode._EST_CACHE.clear()
    transcode._est_fast = lambda d: None
    transcode._bundle_str = lambda d: None
    try:
        return transcode.to_json(kind, data)
    finally:
        transcode._est_fast, transcode._bundle_str = saved
        transcode._EST_CACHE.clear()


KS = [0, 1, 127, 128, 255, 256, 65535, 65536, 2**32 - 1, 2**32]
RUNS = ["r", "x" * 31, "y" * 32, "run-\u00e9"]


def test_the_byte_readers_give_the_general_paths_json_and_back_the_wire_bytes():
    rng = np.random.default_rng(7)
    for run in RUNS:
        for k in KS:
            x = rng.normal(size=4) * 10.0 ** rng.integers(-300, 300, size=4)
            x[0] = -0.0
            e = _est(run, 2, k, x, psi_in=b"\x01\x00\x01", psi_out=b"\xff\x00\x00")
            js = transcode.to_json("est", e)
            assert js is not None and js == _general("est", e), (run, k)
            assert transcode.to_msgpack("est", js) == e
            est = [_est(run, j, k, rng.normal(size=4)) for j in (1, 3, 4)]
            for item in est:
                transcode.to_json("est", item)
            b = wire.Bundle.assemble(run, 2, k, est, [1, 3], stamp=1_800_000_000_000_000_001, atk=bool(k & 1))
            jb = transcode.to_json("bundle", b)
            assert jb is not None and jb == _general("bundle", b), (run, k)
            assert transcode.to_msgpack("bundle", jb) == b


def test_values_the_json_cannot_give_back_are_not_json_on_either_path():
    for x in ([float("nan"), 1.0], [1.0, float("inf")]):
        e = _est("r", 1, 3, x)
        assert transcode.to_json("est", e) is None and _general("est", e) is None
    e = _est("r", 1, 3, [1.0], stamp=5)  # a stamp in a short form: the general path decides
    js = transcode.to_json("est", e)
    assert js is not None and transcode.to_msgpack("est", js) == e


def test_no_byte_string_breaks_the_json_and_any_json_gives_back_its_bytes():
    """Mutated est and bundle messages: to_json never raises, and whatever it returns turns back
    into exactly the bytes it was given (else it must return None, and the message goes raw)."""
    rng = np.random.default_rng(11)
    est = [_est("fz", j, 300, rng.normal(size=3)) for j in (1, 2)]
    seeds = [("est", e) for e in est] + [("bundle", wire.Bundle.assemble("fz", 3, 300, est, [2], atk=True))]
    for e in est:
        transcode.to_json("est", e)
    n_json = 0
    for i in range(6000):
        kind, data = seeds[i % len(seeds)]
        buf = bytearray(data)
        for _ in range(int(rng.integers(1, 4))):
            op = rng.integers(3)
            p = int(rng.integers(len(buf) + (op == 2)))
            if op == 0:
                buf[p] = int(rng.integers(256))
            elif op == 1:
                del buf[p]
            else:
                buf.insert(p, int(rng.integers(256)))
        m = bytes(buf)
        js = transcode.to_json(kind, m)
        if js is not None:
            n_json += 1
            assert transcode.to_msgpack(kind, js) == m
    assert n_json > 0  # some mutations are still records (a changed digit of a float, say)


@pytest.mark.parametrize("old,new", [
    (b"\xa1k\x05", b"\xa1k\xcc\x05"), (b"\xa1k\x05", b"\xa1k\xcd\x00\x05"),
    (b"\xa1k\x05", b"\xa1k\xce\x00\x00\x00\x05"), (b"\xa4from\x02", b"\xa4from\xcc\x02"),
    (b"\xa3run\xa2rr", b"\xa3run\xd9\x02rr"), (b"\xa1t\xcb", b"\xa1t\xca"),
])
def test_a_value_not_in_msgpacks_shortest_form_is_never_json(old, new):
    e = _est("rr", 2, 5, [1.0, 2.0])
    transcode.to_json("est", e)
    bad = e.replace(old, new, 1)
    assert bad != e
    b = wire.Bundle.assemble("rr", 3, 5, [e], [], stamp=1_800_000_000_000_000_002)
    for kind, data in (("est", bad), ("est", e + b"\x00"), ("bundle", b.replace(e, bad)), ("bundle", b + b"\xc0")):
        js = transcode.to_json(kind, data)
        assert js is None or transcode.to_msgpack(kind, js) == data, (kind, data)
