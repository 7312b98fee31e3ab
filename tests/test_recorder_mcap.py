"""MCAP log: write protocol-exact messages (built with nashnet.core.wire), read them back."""

from __future__ import annotations

import json
import os
import time

import msgpack
import numpy as np
import pytest
from mcap.reader import make_reader

from nashnet.core import wire
from nashnet.core.keys import Keys
from nashnet.recorder import mcap_log as ml
from nashnet.recorder.synthetic import SyntheticRun, write_synthetic_mcap

RUN = "t1"
K = Keys(RUN)


def _messages(steps: int = 50, N: int = 3):
    """(key, bytes, log_time, stamp) of a small protocol-exact exchange."""
    out = []
    t = 1_800_000_000_000_000_000
    for k in range(steps):
        for j in range(1, N + 1):
            stamp = t - 1000 * j - 7  # sender's clock, before the receive time
            data = wire.Estimate(RUN, j, k, k * 0.1, np.full(N, float(k + j)), np.zeros(N, np.int8),
                                 np.zeros(N, np.int8), stamp=stamp).encode()
            out.append((K.out(j), data, t, stamp))
            t += 500
        if k == 10:
            stamp = t - 3
            out.append((K.jam(2, 1), wire.AttackEvent(RUN, (2, 1), True, k, k * 0.1, stamp=stamp).encode(), t, stamp))
            t += 500
    stamp = t - 11
    out.append((K.report("player/1"), wire.Report(RUN, "player/1", {"steps": steps}, stamp=stamp).encode(), t, stamp))
    return out


@pytest.mark.parametrize("encoding", ["json", "msgpack"])
def test_roundtrip_counts_metadata_attachment_sequence_publish_time(tmp_path, encoding):
    path = tmp_path / "a.mcap"
    msgs = _messages()
    md = ml.run_metadata(run=RUN, scenario_text="[game]\nkind = 'energy'\n", ne=[1.0, 2.0, 3.0], n_players=3,
                         edges=[(2, 1), (3, 2), (1, 3)], algorithm={"kind": "resilient", "step": 0.1},
                         versions={"nashnet": "test"})
    with ml.McapLogWriter(path, md, [("scenario.toml", b"[game]\n", "application/toml")], encoding=encoding) as w:
        for key, data, t, _ in msgs:
            w.write(key, data, t)
    log = ml.read_log(path)
    assert log.closed_cleanly and log.error is None
    assert log.recovered_bytes == log.file_size == os.path.getsize(path)
    assert len(log.messages) == len(msgs)
    # per channel: counts, sequence 1..n in order, data byte-identical, times
    expected_counts: dict[str, int] = {}
    for key, *_ in msgs:
        expected_counts[key] = expected_counts.get(key, 0) + 1
    assert log.counts == expected_counts
    seq: dict[str, int] = {}
    for m, (key, data, t, stamp) in zip(log.messages, msgs):
        seq[key] = seq.get(key, 0) + 1
        assert (m.topic, m.data, m.log_time, m.publish_time, m.sequence) == (key, data, t, stamp, seq[key])
    # metadata as given, plus the final counts record
    for name, rec in md.items():
        assert log.metadata[name] == rec
    assert {k: int(v) for k, v in log.metadata["counts"].items()} == expected_counts
    assert json.loads(log.metadata["ne"]["x"]) == [1.0, 2.0, 3.0]
    assert [(a.name, a.data, a.media_type) for a in log.attachments] == [("scenario.toml", b"[game]\n", "application/toml")]
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary.chunk_indexes and {c.compression for c in summary.chunk_indexes} == {"zstd"}
    if encoding == "msgpack":  # the format before issue 22: one schema shared by all channels, msgpack
        assert len(summary.schemas) == 1
        (schema,) = summary.schemas.values()
        assert schema.name == wire.SCHEMA_NAME and schema.encoding == "jsonschema"
        assert json.loads(schema.data) == wire.SCHEMA
        assert sorted(ch.topic for ch in summary.channels.values()) == sorted(expected_counts)
        assert {ch.message_encoding for ch in summary.channels.values()} == {"msgpack"}
        assert {ch.schema_id for ch in summary.channels.values()} == {schema.id}
    else:  # json, a schema per record kind, and the events also as foxglove.Log on P/log
        names = {sid: sc.name for sid, sc in summary.schemas.items()}
        assert sorted(names.values()) == ["foxglove.Log", "nashnet.attack", "nashnet.est", "nashnet.report"]
        assert {sc.encoding for sc in summary.schemas.values()} == {"jsonschema"}
        assert {ch.message_encoding for ch in summary.channels.values()} == {"json"}
        by_topic = {ch.topic: names[ch.schema_id] for ch in summary.channels.values()}
        assert by_topic == {K.out(1): "nashnet.est", K.out(2): "nashnet.est", K.out(3): "nashnet.est",
                            K.jam(2, 1): "nashnet.attack", K.report("player/1"): "nashnet.report",
                            f"nashnet/{RUN}/log": "foxglove.Log"}
        with open(path, "rb") as f:
            got = [(c.topic, json.loads(m.data)) for _, c, m in make_reader(f).iter_messages()]
        first = next(d for t, d in got if t == K.out(2))
        assert first["x"] == [2.0, 2.0, 2.0] and first["psi_in"] == [0, 0, 0] and first["from"] == 2
        logs = [d for t, d in got if t.endswith("/log")]
        assert [d["level"] for d in logs] == [3, 2] and "edge [2, 1]" in logs[0]["message"]
        assert logs[1]["message"].startswith("player/1 reported")
        assert ml.check(path)["intact"] and log.derived_messages == 2
    # and the strict decoder accepts every stored message on the key it came on
    for m in log.messages:
        assert wire.decode(m.data, key=m.topic, run=RUN).stamp == m.publish_time


def test_check_summarises_a_clean_file(tmp_path):
    path = tmp_path / "s.mcap"
    run, counts = write_synthetic_mcap(str(path), SyntheticRun(steps=30))
    info = ml.check(path)
    assert info["closed_cleanly"] and info["channels"] == dict(sorted(counts.items()))
    assert info["messages"] == sum(counts.values())
    assert info["recovered_bytes"] == info["file_size"] and info["lost_bytes"] == 0
    assert info["duration_s"] == pytest.approx((sum(counts.values()) - 1) * run.dt_ns / 1e9)
    assert {"scenario", "ne", "graph", "algorithm", "counts"} <= set(info["metadata"])
    assert info["attachments"] == ["scenario.toml"]
    text = ml.format_check(info)
    assert "closed cleanly" in text and K.out(1).replace(RUN, "synth") in text


def test_undecodable_bytes_are_kept_and_get_receive_time(tmp_path):
    path = tmp_path / "u.mcap"
    junk = [b"\xc1not msgpack", msgpack.packb([1, 2, 3]), msgpack.packb({"stamp": "x"})]
    with ml.McapLogWriter(path) as w:
        for i, d in enumerate(junk):
            w.write(K.out(1), d, 1000 + i)
    log = ml.read_log(path)
    assert [(m.data, m.log_time, m.publish_time) for m in log.messages] == [(d, 1000 + i, 1000 + i) for i, d in enumerate(junk)]


def test_flushed_chunks_are_readable_before_close(tmp_path):
    """What the writer flushed (at least every flush_interval of receive time) is on disk."""
    path = tmp_path / "f.mcap"
    w = ml.McapLogWriter(path, {"run": {"run": RUN}}, flush_interval=0.5)
    t0 = 1_800_000_000_000_000_000
    data = wire.Report(RUN, "player/1", {}, stamp=t0).encode()
    for i in range(2000):  # 2 s of receive time, 1 ms apart
        w.write(K.report("player/1"), data, t0 + i * 1_000_000)
    log = ml.read_log(path)  # the writer is still open: no footer yet
    assert not log.closed_cleanly and log.metadata["run"] == {"run": RUN}
    last = max(m.log_time for m in log.messages)
    assert last >= t0 + 1_999 * 1_000_000 - 500_000_000  # at most one flush interval behind
    assert [m.sequence for m in log.messages] == list(range(1, len(log.messages) + 1))
    w.close()
    assert ml.read_log(path).closed_cleanly


def test_truncated_file_recovers_every_complete_chunk(tmp_path):
    full = tmp_path / "full.mcap"
    run = SyntheticRun(steps=400)
    w = ml.McapLogWriter(full, run.metadata(), chunk_size=16 * 1024)
    for key, data, t in run.messages():
        w.write(key, data, t)
    w.flush()
    unclosed = full.read_bytes()  # as a killed writer leaves it: no summary, no footer
    w.close()
    all_msgs = ml.read_log(full).messages
    for cut in (len(unclosed), len(unclosed) - 3, len(unclosed) // 2, len(unclosed) // 5 + 11, 200):
        p = tmp_path / f"cut{cut}.mcap"
        p.write_bytes(unclosed[:cut])
        log = ml.read_log(p)
        assert not log.closed_cleanly and log.error
        assert log.file_size == cut and log.recovered_bytes <= cut
        assert log.messages == all_msgs[: len(log.messages)]  # a prefix, nothing invented
        info = ml.check(p)
        assert not info["closed_cleanly"] and info["messages"] == len(log.messages)
        assert info["recovered_bytes"] == log.recovered_bytes
        if cut == len(unclosed):
            assert len(log.messages) == len(all_msgs)  # every flushed chunk
            assert log.metadata["ne"] == run.metadata()["ne"]
    # a reader that needs the footer refuses the same bytes
    with open(tmp_path / f"cut{len(unclosed) // 2}.mcap", "rb") as f:
        with pytest.raises(Exception):
            list(make_reader(f).iter_messages())


def test_not_an_mcap_file(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello world, not mcap")
    log = ml.read_log(p)
    assert not log.closed_cleanly and not log.messages and "magic" in log.error


def test_a_count_only_writer_counts_every_message_and_writes_none(tmp_path):
    """The benchmarks' floor of recording: the counts a run's checks compare, no messages."""
    path = tmp_path / "floor.mcap"
    w = ml.McapLogWriter(path)
    w.count_only = True
    for i in range(5):
        assert w.write("P/out/1", b"x", 10 + i) == i + 1
    w.write("P/in/2", b"y", 20)
    assert w.close() == {"P/out/1": 5, "P/in/2": 1}
    with open(path, "rb") as fh:
        assert list(make_reader(fh).iter_messages()) == []


@pytest.mark.parametrize("encoding,hot_only", [("json", False), ("json", True), ("msgpack", False)])
def test_write_many_writes_the_same_file_as_write_one_by_one(tmp_path, encoding, hot_only):
    """The batch path for the jammer's taps puts its records straight into python-mcap's open
    chunk: the file must be the one ``write`` makes, byte for byte (within one chunk), and read
    back the same across chunks, with python-mcap's own summary agreeing."""
    now = time.time_ns()  # the flush interval counts from the writer's wall clock
    msgs = [(key, data, t - 1_800_000_000_000_000_000 + now) for key, data, t, _ in _messages(steps=40)]
    if hot_only:  # what the jammer's taps carry (out/*, in/*): the batch path also in json
        msgs = [m for m in msgs if "/out/" in m[0]]
        e = [wire.decode(m[1]) for m in msgs[:2]]
        msgs.append((K.inbox(3), wire.Bundle(RUN, 3, e[0].k, tuple(e), (), stamp=e[0].stamp + 5).encode(), msgs[-1][2] + 1))
    # no stamp: publish time = log time (in json a raw channel: write_many's first batch falls back)
    msgs.insert(len(msgs) // 2 - 1, (K.inbox(2), b"\xc1undecodable", msgs[len(msgs) // 2 - 1][2]))
    msgs.append((K.inbox(2), b"\xc1again", msgs[-1][2] + 1))
    md = ml.run_metadata(run=RUN)
    hour = dict(flush_interval=3600, encoding=encoding)
    one, many = tmp_path / "one.mcap", tmp_path / "many.mcap"
    # (flush_interval: chunks end at the same messages, not at clock ticks)
    half = len(msgs) // 2
    with ml.McapLogWriter(one, md, **hour) as w:
        for batch in (msgs[:half], msgs[half:]):
            for topic in dict.fromkeys(m[0] for m in batch):  # write_many declares a batch's new channels first
                w.channel_id(topic)
            for m in batch:
                w.write(*m)
        assert w.unstamped == 2
    with ml.McapLogWriter(many, md, **hour) as w:
        assert w._fast is not None, "python-mcap's internals changed: write_many falls back to write"
        n = w.write_many(msgs[:half])  # its raw channel is new: write by write, as the first file
        if hot_only:
            w.write = _must_not_be_called  # the raw channel is there now: the batch path, also in json
        assert n + w.write_many(iter(msgs[half:])) == len(msgs)
        assert w.write_many([]) == 0
        assert w.unstamped == 2  # counted on the batch path as by write
    # every record, the summary and its offsets: identical
    assert one.read_bytes() == many.read_bytes()

    # many chunks (a small chunk size), new channels in mid-stream, out-of-order log times
    small = dict(chunk_size=2048, encoding=encoding)
    rng = np.random.default_rng(3)
    order = rng.permutation(len(msgs))
    shuffled = [(msgs[i][0], msgs[i][1], msgs[int(i)][2] + int(rng.integers(0, 5000))) for i in order]
    with ml.McapLogWriter(one, md, **small) as w:
        for m in shuffled:
            w.write(*m)
    with ml.McapLogWriter(many, md, **small) as w:
        for lo in range(0, len(shuffled), 37):
            w.write_many(shuffled[lo:lo + 37])
    a, b = ml.read_log(one), ml.read_log(many)
    assert a.closed_cleanly and b.closed_cleanly
    assert [tuple(m) for m in a.messages] == [tuple(m) for m in b.messages]
    assert a.counts == b.counts
    with open(many, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary.statistics.message_count == len(msgs) + b.derived_messages
    assert summary.statistics.message_start_time == min(m[2] for m in shuffled)
    assert summary.statistics.message_end_time == max(m[2] for m in shuffled)
    assert sum(summary.statistics.channel_message_counts.values()) == len(msgs) + b.derived_messages
    assert len(summary.chunk_indexes) > 3
    with open(many, "rb") as fh:  # the seeking reader, by the chunks' message indexes, in log-time order
        got = [(c.topic, m.log_time, m.data) for _, c, m in make_reader(fh).iter_messages(log_time_order=True)]
    assert sorted(got, key=lambda r: r[1]) == got and len(got) == len(msgs) + b.derived_messages
    if encoding == "msgpack":
        assert sorted(got) == sorted((k, t, d) for k, d, t in shuffled)
    assert sorted((m.topic, m.log_time, m.data) for m in b.messages) == sorted((k, t, d) for k, d, t in shuffled)


def _must_not_be_called(*a):
    raise AssertionError("write_many fell back to write")


def test_write_many_without_the_batch_path_is_write_one_by_one(tmp_path, monkeypatch):
    """NASHNET_MCAP_BATCH=0 (the benchmarks' A/B), or a python-mcap whose internals differ:
    write_many goes through write, and the file is the same."""
    monkeypatch.setenv("NASHNET_MCAP_BATCH", "0")
    msgs = [(key, data, t) for key, data, t, _ in _messages(steps=20)]
    with ml.McapLogWriter(tmp_path / "slow.mcap") as w:
        assert w._fast is None
        assert w.write_many(iter(msgs)) == len(msgs)
    log = ml.read_log(tmp_path / "slow.mcap")
    assert [(m.topic, m.data, m.log_time) for m in log.messages] == msgs


def test_write_many_flushes_by_this_hosts_clock_not_by_the_items_log_times(tmp_path):
    """A tap's log times are the jammer's clock: one an hour ahead (or behind) of the recorder's
    must neither flush every batch nor stop the periodic flush."""
    msgs = [(key, data, t) for key, data, t, _ in _messages(steps=10)]
    for skew in (3600 * 10**9, -3600 * 10**9):
        with ml.McapLogWriter(tmp_path / "skew.mcap", flush_interval=0.05) as w:
            f0 = w.flushes
            now = time.time_ns()
            for b in range(4):  # four batches at once: no flush due
                w.write_many([(k, d, now + skew + b) for k, d, _ in msgs])
            assert w.flushes == f0
            time.sleep(0.06)
            w.write_many([(k, d, now + skew) for k, d, _ in msgs])  # 60 ms later: one flush
            assert w.flushes == f0 + 1
        assert ml.read_log(tmp_path / "skew.mcap").closed_cleanly


def test_export_streams_a_file_into_the_other_encoding_and_back_losing_nothing(tmp_path):
    """`nashnet export` (and the recorder's JSON record, made from its wire spool at the end of a run):
    every message with its topic, times, sequence and bytes; the metadata and attachments; counts anew."""
    from nashnet.recorder.export import export

    src = tmp_path / "a.msgpack.mcap"
    msgs = _messages()
    md = ml.run_metadata(run=RUN, ne=[1.0, 2.0, 3.0], n_players=3, versions={"nashnet": "test"})
    with ml.McapLogWriter(src, md, [("scenario.toml", b"[game]\n", "application/toml")], encoding="msgpack") as w:
        for key, data, t, _ in msgs:
            w.write(key, data, t)
    res = export(src, "json")
    assert res.out == str(tmp_path / "a.json.mcap") and res.messages == len(msgs) and res.source_closed_cleanly
    back = export(res.out, "msgpack", tmp_path / "b.mcap")
    a, j, b = ml.read_log(src), ml.read_log(res.out), ml.read_log(back.out)
    assert j.encodings == {"json": 6} and b.encodings == {"msgpack": 5}  # json: P/log too (foxglove.Log)
    for log in (j, b):
        assert log.closed_cleanly and list(log.messages) == list(a.messages)  # topic, times, sequence, bytes
        assert log.metadata == a.metadata  # `counts` written anew: the same
        assert [(x.name, x.data, x.media_type) for x in log.attachments] == [
            (x.name, x.data, x.media_type) for x in a.attachments]
    with pytest.raises(ValueError, match="is the input file"):
        export(src, "json", src)
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap at all")
    with pytest.raises(ValueError, match="junk.mcap"):
        export(tmp_path / "junk.mcap", "json", tmp_path / "junk.json.mcap")
    assert not (tmp_path / "junk.json.mcap").exists()  # nothing half-made left behind


def test_a_spools_taps_read_as_the_messages_they_carry(tmp_path):
    """A recorder's spool keeps the jammer's taps whole while a run is on; read back (replay,
    export, --check of a spool a killed recorder left), each tap is its items: on their topics, at
    the jammer's clock, their own stamps, numbered per topic. A tap that does not decode is counted."""
    path = tmp_path / "s.msgpack.mcap"
    t0 = 1_800_000_000_000_000_000
    est = [m for m in _messages(4, 2) if "/out/" in m[0]]
    items = [[key[len(K.prefix) + 1:], t0 + i, data] for i, (key, data, _t, _s) in enumerate(est)]
    items.append(["out/1", t0 + 99, b"\x93no stamp"])
    with ml.McapLogWriter(path, {}, encoding="msgpack") as w:
        w.write(K.tap(), wire.Tap.pack(RUN, 0, items[:5]), t0 + 1000)
        w.write(K.report("player/1"), _messages(1, 1)[-1][1], t0 + 1001)
        w.write(K.tap(), wire.Tap.pack(RUN, 1, items[5:]), t0 + 1002)
        w.write(K.tap(), b"\x93not a tap", t0 + 1003)
    log = ml.read_log(path)
    got = [(m.topic, m.log_time, m.data, m.sequence) for m in log.messages if m.topic != K.report("player/1")]
    seq: dict[str, int] = {}
    want = []
    for s, t, d in items:
        seq[K.prefix + "/" + s] = seq.get(K.prefix + "/" + s, 0) + 1
        want.append((K.prefix + "/" + s, t, d, seq[K.prefix + "/" + s]))
    assert got == want and K.tap() not in log.counts
    assert [m.topic for m in log.messages].index(K.report("player/1")) == 5  # in file order
    stamps = {m.data: m.publish_time for m in log.messages}
    assert stamps[b"\x93no stamp"] == t0 + 99 and stamps[est[0][1]] == est[0][3]
    assert log.undecodable == 1
    # export carries the items over and says what it could not
    from nashnet.recorder.export import export, main as export_main

    res = export(path, "json")
    assert res.messages == len(log.messages) and res.skipped == {"undecodable messages": 1}
    assert export_main([str(path), "-o", str(tmp_path / "again.mcap")]) == 3  # not all of it: not a success
