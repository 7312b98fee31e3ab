"""The recorder's writer thread: in the CPU's idle time, and never held back by more than
STARVED_S when it gets none (in-process: a deque for the Zenoh FIFO, a real MCAP file)."""
from __future__ import annotations

import collections
import os
import sys
import threading
import time

import pytest

from nashnet.core import wire
from nashnet.core.keys import Keys
from nashnet.recorder import mcap_log as ml
from nashnet.recorder.process import _Writer

KEYS = Keys("w1")
linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SCHED_IDLE is Linux's")


def _writer(tmp_path, buf, priority, **kw):
    mw = ml.McapLogWriter(tmp_path / "w.mcap", encoding="msgpack")
    report = KEYS.report("player/1")
    wt = _Writer(mw, {report: "player/1"}, None, timeout=30, idle_timeout=None, linger=0.0, buf=buf,
                 keys=KEYS, priority=priority, **kw)
    return mw, wt, report


def _fill(buf, report, n):
    now = time.time_ns()
    for i in range(n):
        buf.append((KEYS.status("player/1"), b"m%d" % i, now + i))
    buf.append((report, wire.Report(KEYS.run, "player/1", {}).encode(), now + n))


def _finish(mw, wt, path, deadline_s=20.0):
    deadline = time.monotonic() + deadline_s
    while not wt.done.is_set() and time.monotonic() < deadline:
        wt.watch()
        time.sleep(0.02)
    assert wt.done.is_set(), "the writer never finished"
    mw.close()
    return ml.read_log(path)


@linux_only
def test_the_writer_thread_runs_in_idle_time_and_writes_everything(tmp_path):
    buf = collections.deque()
    mw, wt, report = _writer(tmp_path, buf, "idle")
    wt.start()
    deadline = time.monotonic() + 5
    while not wt.idle and time.monotonic() < deadline:
        time.sleep(0.01)
    th = next(t for t in threading.enumerate() if t.name == "nashnet-recorder-writer")
    assert os.sched_getscheduler(th.native_id) == os.SCHED_IDLE
    assert os.sched_getscheduler(0) != os.SCHED_IDLE  # the caller's thread is left as it was
    _fill(buf, report, 500)
    log = _finish(mw, wt, tmp_path / "w.mcap")
    assert wt.stopped_by == "reports" and wt.error is None
    assert log.counts == {KEYS.status("player/1"): 500, report: 1}
    assert wt.stats()["priority"] == "idle"


def test_a_starved_idle_writer_is_stood_in_for_and_nothing_is_written_twice(tmp_path, monkeypatch):
    """The idle writer takes one turn, then sleeps far longer than STARVED_S (as a writer the
    scheduler never runs would): watch(), on the caller's thread, writes everything in its place
    and ends the record; the writer, waking later, writes nothing more."""
    buf = collections.deque()
    mw, wt, report = _writer(tmp_path, buf, "idle")
    monkeypatch.setattr(wt, "POLL_S", 1.0)  # 4 x STARVED_S: the stand-in (after 0.25 s) writes all 1001 first
    wt.start()
    started = wt.beat
    deadline = time.monotonic() + 5
    while wt.beat == started and time.monotonic() < deadline:
        time.sleep(0.005)  # its first turn: nothing waiting yet, then its long sleep
    _fill(buf, report, 1000)
    if not wt.idle:
        pytest.skip("no SCHED_IDLE on this OS: the writer ran at normal priority, nothing to stand in for")
    log = _finish(mw, wt, tmp_path / "w.mcap")
    assert wt.rescued == 1001 and wt.stopped_by == "reports"
    assert log.counts == {KEYS.status("player/1"): 1000, report: 1}
    deadline = time.monotonic() + 10  # the writer's sleep ends: it sees the record is done and stops
    while any(t.name == "nashnet-recorder-writer" for t in threading.enumerate()) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(t.name == "nashnet-recorder-writer" for t in threading.enumerate())
    assert wt.rescued == 1001 and sum(mw.counts.values()) == 1001  # it wrote nothing more


def test_a_normal_writer_needs_no_stand_in(tmp_path):
    buf = collections.deque()
    mw, wt, report = _writer(tmp_path, buf, "normal")
    wt.start()
    _fill(buf, report, 200)
    log = _finish(mw, wt, tmp_path / "w.mcap")
    assert wt.stats() == {"priority": "normal", "rescued": 0, "stand_ins": 0}
    assert sum(log.counts.values()) == 201


def test_a_priority_that_is_not_one_is_refused(tmp_path):
    mw = ml.McapLogWriter(tmp_path / "w.mcap", encoding="msgpack")
    with pytest.raises(ValueError, match="priority must be 'idle' or 'normal'"):
        _Writer(mw, {}, None, None, None, 0.0, buf=collections.deque(), priority="low")
    mw.close()
