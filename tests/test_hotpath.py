"""The hot path's codec against the strict one: the same bytes out, and never a message accepted
that the strict decoder rejects (nor read differently from it)."""
import time

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nashnet.core import hotpath, wire
from nashnet.core.keys import Keys

RUN, N, n = "hot", 5, 5
KS = Keys(RUN, N)


def est(j, k, x=None, psi_in=None, psi_out=None, run=RUN):
    return wire.Estimate(run=run, src=j, k=k, t=k * 0.01, x=np.arange(n, dtype=float) + j if x is None else x,
                         psi_in=np.zeros(N, np.int8) if psi_in is None else psi_in,
                         psi_out=np.zeros(N, np.int8) if psi_out is None else psi_out).encode()


def test_writer_makes_the_estimate_bytes():
    w = hotpath.EstimateWriter(RUN, 3)
    x = np.array([1.5, -2.0, 0.0, 1e300, -1e-300])
    pin, pout = bytes([0, 1, 0, 0, 1]), bytes([0, 0, 255, 0, 0])
    b = w.encode(7, 0.07, x.tobytes(), pin, pout)
    rec = wire.decode(b, run=RUN, key=KS.out(3), n=n, players=N)
    assert (rec.src, rec.k, rec.t) == (3, 7, 0.07)
    assert rec.x.tobytes() == x.tobytes() and rec.psi_in.tobytes() == pin and rec.psi_out.tobytes() == pout
    same = wire.Estimate(run=RUN, src=3, k=7, t=0.07, x=x, psi_in=np.frombuffer(pin, np.int8),
                         psi_out=np.frombuffer(pout, np.int8), stamp=rec.stamp).encode()
    assert b == same  # byte for byte what Estimate.encode writes


def test_reader_reads_what_the_strict_decoder_reads():
    r = hotpath.Reader(RUN, n, N, senders=[4, 5])
    assert r.estimate(est(4, 9), 4) == 9
    assert r.estimate(est(4, 9), 3) is None  # not what its key says
    b = est(4, 9)
    strict = wire.decode(b, run=RUN, key=KS.out(4), n=n, players=N)
    assert r.estimate_x(b, 4) == (9, strict.x.tobytes(), strict.stamp)  # the pattern's reading
    odd = msgpack.packb(msgpack.unpackb(b), use_single_float=True)  # t as a float32: not the pattern
    assert r.estimate_x(odd, 4) == (9, strict.x.tobytes(), strict.stamp) and r.estimate_x(odd, 3) is None
    b = wire.Bundle.assemble(RUN, 1, 9, [est(4, 9)], [5])
    k, stamp, items, jam, atk = r.bundle(b, 1)
    strict = wire.decode(b, run=RUN, key=KS.inbox(1), n=n, players=N)
    assert (k, stamp, jam, atk) == (strict.k, strict.stamp, list(strict.jam), None)
    assert items == [(e.src, e.x.tobytes(), e.stamp) for e in strict.est]
    assert r.bundle_rows(b, 1) == (9, bytes([4]), (strict.est[0].x.tobytes(),), bytes([5]), None)  # no stamps
    odd = msgpack.packb(msgpack.unpackb(b), use_single_float=True)  # not our bytes: read field by field
    assert r.bundle_rows(odd, 1) == (9, (4,), (strict.est[0].x.tobytes(),), (5,), None)
    for said in (True, False):  # the jammer's announcement of the network's attack state
        b = wire.Bundle.assemble(RUN, 1, 9, [est(4, 9)], [5], atk=said)
        assert wire.decode(b, run=RUN, key=KS.inbox(1), n=n, players=N).atk is said
        assert r._layout.bundle_head(1).match(b) is not None  # our bytes: the pattern reads them
        assert r.bundle(b, 1)[4] is said and r.bundle_rows(b, 1)[4] is said
        odd = msgpack.packb(msgpack.unpackb(b), use_single_float=True)
        assert r.bundle_rows(odd, 1) == (9, (4,), (strict.est[0].x.tobytes(),), (5,), said)
    # a 9-entry header without atk, or an 8-entry one with it: not sure, and the strict decoder rejects
    lying = b"\x89" + wire.Bundle.assemble(RUN, 1, 9, [est(4, 9)], [5])[1:]
    assert r.bundle(lying, 1) is None and wire.safe_decode(lying, run=RUN, key=KS.inbox(1)) is None
    lying = b"\x88" + wire.Bundle.assemble(RUN, 1, 9, [est(4, 9)], [5], atk=True)[1:]
    assert r.bundle(lying, 1) is None and wire.safe_decode(lying, run=RUN, key=KS.inbox(1)) is None
    assert r.bundle(b, 2) is None and r.bundle_rows(b, 2) is None  # another receiver's
    other = wire.Bundle.assemble(RUN, 1, 9, [est(3, 9)], [])
    assert r.bundle(other, 1) is None  # 3 is not an in-neighbour: the strict path decides
    wire.decode(other, run=RUN, key=KS.inbox(1), n=n, players=N)  # ... and it is well formed


@pytest.mark.parametrize("dst,k,srcs,jam", [(1, 0, [4, 5], []), (1, 9, [5], [4]), (1, 70000, [], [4, 5]),
                                            (2, 2**40, [4], []), (3, 127, [4, 5], [])])
def test_the_jammers_writer_makes_the_bundle_bytes(dst, k, srcs, jam):
    raws = [est(j, k) for j in srcs]
    w = hotpath.BundleWriter(RUN)
    for stamp in (0, 1, 2**32, time.time_ns()):
        for atk in (None, True, False):
            assert (w.encode(dst, k, raws, jam, stamp=stamp, atk=atk)
                    == wire.Bundle.assemble(RUN, dst, k, raws, jam, stamp=stamp, atk=atk))
    for atk in (None, True, False):
        rec = wire.decode(w.encode(dst, k, raws, jam, atk=atk), run=RUN, key=KS.inbox(dst), n=n, players=N)
        assert (rec.dst, rec.k, [e.src for e in rec.est], list(rec.jam), rec.atk) == (dst, k, srcs, jam, atk)


def test_our_own_bytes_take_the_pattern_and_others_still_get_in():
    """Our writers' bytes are read by the compiled pattern; a valid message encoded otherwise
    (here: k as a uint16) misses it and is still read, by unpacking."""
    r = hotpath.Reader(RUN, n, N, senders=[4, 5])
    assert r._layout.estimate(4).fullmatch(est(4, 300)) is not None
    b = wire.Bundle.assemble(RUN, 1, 300, [est(4, 300)], [5])
    assert r._layout.bundle_head(1).match(b) is not None
    assert r.bundle(b, 1)[0] == 300 and r.estimate(est(4, 300), 4) == 300
    wide = est(4, 5).replace(b"\xa1k\x05", b"\xa1k\xcd\x00\x05")  # k in a longer int: still ours to read
    assert r._layout.estimate(4).fullmatch(wide) is not None
    assert r.estimate(wide, 4) == 5 == wire.decode(wide, run=RUN, key=KS.out(4), n=n, players=N).k
    odd = msgpack.packb(msgpack.unpackb(est(4, 5)), use_single_float=True)  # t as a float32
    assert r._layout.estimate(4).fullmatch(odd) is None
    assert r.estimate(odd, 4) == 5 == wire.decode(odd, run=RUN, key=KS.out(4), n=n, players=N).k


@pytest.mark.parametrize("payload", [
    est(4, 1, x=np.array([0.0, np.nan, 0, 0, 0])),
    est(4, 1, x=np.array([0.0, np.inf, 0, 0, 0])),
    est(4, 1, x=np.zeros(4)),
    est(4, 1, psi_in=np.array([0, 2, 0, 0, 0], np.int8)),
    est(4, 1, psi_out=np.array([0, 1, 0, 0, 0], np.int8)),
    est(4, 1, run="other"),
    msgpack.packb({**msgpack.unpackb(est(4, 1)), "v": True}),
    msgpack.packb({**msgpack.unpackb(est(4, 1)), "k": -1}),
    msgpack.packb({**msgpack.unpackb(est(4, 1)), "t": 1}),
    msgpack.packb({**msgpack.unpackb(est(4, 1)), "extra": 1}),
    b"\xc1", b"",
])
def test_reader_is_never_sure_of_a_bad_estimate(payload):
    r = hotpath.Reader(RUN, n, N)
    assert r.estimate(payload, 4) is None and r.estimate_x(payload, 4) is None
    assert wire.safe_decode(payload, run=RUN, key=KS.out(4), n=n, players=N) is None


def test_a_sum_that_overflows_is_left_to_the_strict_decoder():
    big = est(4, 1, x=np.full(n, 1.5e308))  # every value finite, their sum is not
    r = hotpath.Reader(RUN, n, N)
    assert r.estimate(big, 4) == 1  # the pattern tests each value's exponent: exact
    assert r._estimate_unpacked(big, 4) is None  # the unpacking tier sums: a false "not sure"
    assert wire.safe_decode(big, run=RUN, key=KS.out(4), n=n, players=N) is not None


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("where", range(n))
def test_the_pattern_finds_a_non_finite_value_anywhere(bad, where):
    x = np.arange(n, dtype=float)
    x[where] = bad
    r = hotpath.Reader(RUN, n, N, senders=[4, 5])
    assert r._layout.estimate(4).fullmatch(est(4, 1, x=x)) is None
    assert r._layout.estimate(4).fullmatch(est(4, 1, x=np.full(n, -1.7e308))) is not None
    assert r.bundle(wire.Bundle.assemble(RUN, 1, 1, [est(4, 1, x=x)], []), 1) is None
    t_bad = wire.Estimate(run=RUN, src=4, k=1, t=bad, x=np.zeros(n), psi_in=np.zeros(N, np.int8),
                          psi_out=np.zeros(N, np.int8)).encode()
    assert r.estimate(t_bad, 4) is None


VALID = [est(4, 3), est(5, 3), wire.Bundle.assemble(RUN, 1, 3, [est(4, 3), est(5, 3)], []),
         wire.Bundle.assemble(RUN, 1, 3, [est(5, 3)], [4]), wire.Bundle.assemble(RUN, 1, 3, [], [4, 5]),
         wire.Bundle.assemble(RUN, 1, 3, [est(5, 3)], [4], atk=True),
         wire.Bundle.assemble(RUN, 1, 3, [est(4, 3), est(5, 3)], [], atk=False)]


def _agree(buf):
    r = hotpath.Reader(RUN, n, N, senders=[4, 5])
    for j in (4, 5):
        k, kxs = r.estimate(buf, j), r.estimate_x(buf, j)
        assert (k is None) == (kxs is None)
        if k is not None:
            rec = wire.decode(buf, run=RUN, key=KS.out(j), n=n, players=N)  # raises if the fast path was wrong
            assert (rec.src, rec.k) == (j, k) and kxs == (rec.k, rec.x.tobytes(), rec.stamp)
    got, rows = r.bundle(buf, 1), r.bundle_rows(buf, 1)
    assert (got is None) == (rows is None)  # lockstep's reading is sure exactly when the stamped one is
    if got is not None:
        rec = wire.decode(buf, run=RUN, key=KS.inbox(1), n=n, players=N)
        assert got == (rec.k, rec.stamp, [(e.src, e.x.tobytes(), e.stamp) for e in rec.est], list(rec.jam),
                       rec.atk)
        k, srcs, xs, jam, atk = rows
        assert (k, list(srcs), list(xs), list(jam), atk) == (rec.k, [e.src for e in rec.est],
                                                             [e.x.tobytes() for e in rec.est], list(rec.jam), rec.atk)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(VALID), st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), min_size=1,
                                         max_size=3), st.integers(0, 2))
def test_fuzzed_bytes_fast_accepts_only_what_strict_accepts(buf, flips, cut):
    b = bytearray(buf)
    for pos, val in flips:
        b[pos % len(b)] = val
    _agree(bytes(b[: len(b) - cut] if cut else b))


plain = st.none() | st.booleans() | st.integers(-3, 2**64 - 1) | st.floats() | st.text(max_size=4) \
    | st.binary(max_size=48) | st.lists(st.integers(-1, 7), max_size=3)


@settings(max_examples=200, deadline=None)
@given(st.sampled_from([msgpack.unpackb(b) for b in VALID]), st.data())
def test_fuzzed_fields_fast_accepts_only_what_strict_accepts(obj, data):
    d = dict(obj)
    name = data.draw(st.sampled_from(sorted(d)))
    if name == "est" and d["est"] and data.draw(st.booleans()):  # a field of an embedded estimate
        items = [dict(e) for e in d["est"]]
        e = items[data.draw(st.integers(0, len(items) - 1))]
        e[data.draw(st.sampled_from(sorted(e)))] = data.draw(plain)
        d["est"] = items
    else:
        d[name] = data.draw(plain)
    _agree(msgpack.packb(d))


def test_a_reader_with_no_senders_is_never_sure_of_a_bundle():
    r = hotpath.Reader(RUN, n, N, senders=[])
    assert r.bundle(wire.Bundle.assemble(RUN, 1, 3, [est(4, 3)], []), 1) is None
    assert r.bundle(wire.Bundle.assemble(RUN, 1, 3, [], [4]), 1) is None
