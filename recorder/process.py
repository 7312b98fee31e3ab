"""The recorder process: everything under the run's key prefix, to MCAP (and live to Rerun).

Data path, built so that nothing on a Zenoh thread waits for the disk or for the GIL:

* Zenoh subscribers with ``FifoChannel`` handlers: with ``feed="direct"`` one on ``P/**``;
  with ``feed="tap"`` (a run whose jammer mirrors its hot traffic, ``nashnet jammer --tap``) one
  on each key kind but ``out`` and ``in`` (:meth:`Keys.cold`), whose messages come instead
  inside the jammer's ``tap`` batches and are written one by one, at the jammer's clock, on
  their own topics: the MCAP is the same either way. Samples wait in Rust, and
  no Python code runs on Zenoh's threads (a Python callback appending to a deque is the
  alternative, ``receive="callback"``; it costs more CPU a message (bench/bench_recorder.py),
  because the GIL then bounces between the Zenoh thread and the writer thread);
* one writer thread that takes the samples off the channel, stamps the receive time, writes
  them to :class:`McapLogWriter` (which closes a chunk at least every ``flush_interval`` s),
  notes the ``report`` of every expected role, and hands each batch to the live Rerun sink,
  if any (which decodes it on its own thread, see :mod:`nashnet.display.live`);
* the asyncio side declares the subscriber, *then* the liveliness token ``P/alive/recorder``
  (so the launcher's start barrier implies the recorder is already listening: nothing from
  step 0 on is missed), waits for the writer thread, and publishes ``P/report/recorder``.

It stops when every expected role's report has arrived (then lingers ``linger`` s for
stragglers), on ``stop`` (an asyncio or threading Event; ``main`` sets it on SIGINT/SIGTERM),
or after ``timeout`` s; in every case the MCAP file is closed cleanly with a final ``counts``
metadata record (topic -> messages written), the same counts its report carries.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from nashnet import settings
from nashnet.core import wire
from nashnet.core.keys import Keys, check_role
from nashnet.runtime import door

from .mcap_log import LogAttachment, McapLogWriter, run_metadata

__all__ = [
    "RecorderResult",
    "run_recorder",
    "expected_roles",
    "recorder_argv",
    "add_recorder_args",
    "recorder_main",
    "main",
    "package_versions",
]

ROLE = "recorder"


@dataclass
class RecorderResult:
    path: str
    counts: dict[str, int]  # key expression -> messages written (all of them, own report included)
    total: int
    reported: list[str]  # expected roles whose report arrived
    missing: list[str]  # expected roles whose report did not
    stopped_by: str  # "reports" | "stop" | "timeout" | "idle"
    no_stamp: int  # messages without a decodable stamp (publish_time = receive time)
    max_backlog: int  # most messages the writer took in one go (capped at _Writer.BATCH)
    seconds: float
    file_size: int
    flushes: int
    live: dict[str, Any] | None = None
    data: dict[str, Any] = field(default_factory=dict)  # what report/recorder carried

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def expected_roles(n_players: int, *, jammer: bool = True, launcher: bool = False) -> list[str]:
    """``player/1..N`` (+ ``jammer``, + ``launcher``): the roles whose report ends a run."""
    roles = [f"player/{i}" for i in range(1, n_players + 1)]
    if jammer:
        roles.append("jammer")
    if launcher:
        roles.append("launcher")
    return roles


def package_versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": sys.version.split()[0]}
    for pkg in ("nashnet", "eclipse-zenoh", "mcap", "rerun-sdk", "msgpack", "numpy", "zstandard", "orjson", "foxglove-sdk"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            pass
    return out


class _Writer:
    """Drains the received samples into the MCAP writer (and the live sink), on a thread of its own.

    ``fifos``: Zenoh ``FifoChannel`` handlers, pulled with ``try_recv`` (samples wait in Rust,
    no GIL is taken on the Zenoh thread); ``buf``: the deque a callback appends to.
    ``tap`` (with ``keys``): messages on ``keys.tap()`` are the jammer's batches, unpacked into
    their items, each written on its own topic (:meth:`McapLogWriter.write_many`).

    ``priority="idle"`` (opt-in, NASHNET_RECORD_PRIORITY=idle): the thread runs in the CPU's idle
    time (Linux SCHED_IDLE), so that a waking player takes the core from the writer at once; the
    record waits in the FIFO meanwhile (bench/bench_floor.py --record, docs/recording.md). When
    the idle writer gets no CPU for ``STARVED_S`` while it sleeps, the recorder's asyncio thread
    writes in its place (:meth:`watch`). What no stand-in can undo: an idle thread preempted while
    it holds the GIL stops every Python thread of the process until it runs again, so under
    sustained load from other work the record's end waits for that load (docs/recording.md
    has the measurement). Hence not the default.
    """

    BATCH = 4096
    # An idle-time writer holds the lock for fewer messages: its stand-in waits for the lock
    # at most that long, even when the idle writer is preempted inside it.
    BATCH_IDLE = 256
    STARVED_S = 0.25
    STAND_IN_S = 1.0
    # Between drains. Each wake-up of this thread costs a context switch and the GIL on the
    # cores the run's players need: at 1 ms it woke about once a lockstep step (A/B in
    # bench/bench_floor.py --record). MCAP log times are when a drain took the message, so they
    # lag by up to this much; the sender's stamp (publish time) is exact.
    POLL_S = 0.005

    def __init__(self, writer: McapLogWriter, report_keys: Mapping[str, str], sink: Any, timeout: float | None,
                 idle_timeout: float | None, linger: float, *, fifos: Sequence[Any] = (),
                 buf: collections.deque | None = None, keys: Keys | None = None, tap: bool = False,
                 priority: str = "normal", spool: bool = False) -> None:
        if priority not in ("idle", "normal"):
            raise ValueError(f"priority must be 'idle' or 'normal', not {priority!r}")
        self.fifos = list(fifos)
        self.buf = buf
        self.writer = writer
        self.report_keys = dict(report_keys)  # key -> role
        self.reported: list[str] = []
        self.sink = sink
        self.timeout = timeout
        self.idle_timeout = idle_timeout
        self.linger = linger
        self.stop_event = threading.Event()  # external stop: finish after draining
        self.finish_event = threading.Event()  # stop now (after draining)
        self.stopped_by = ""
        self.max_backlog = 0
        self.error: BaseException | None = None
        self.done = threading.Event()
        self.last_message = time.monotonic()
        self.lock = threading.Lock()  # one drain at a time: the writer thread(s), the asyncio side at the end
        self.tap_key = keys.tap() if tap and keys is not None else None
        self.prefix = "" if keys is None else keys.prefix + "/"
        self.run_id = None if keys is None else keys.run
        self.taps = 0  # tap messages unpacked
        self.tap_items = 0
        self.tap_gaps = 0  # taps whose seq skipped ahead (one lost on the way)
        self.tap_next = 0
        self.tap_rejected = wire.RejectCounter()
        # spool: each tap is written as it came, one message; the record gets its items when it is
        # made from the spool (mcap_log reads a tap channel as its items). So the hot traffic costs
        # the writer a decode (the check) and a count a message, not a write of its own.
        self.spool = spool
        self.tap_counts: collections.Counter = collections.Counter()  # suffix -> items in the spool's taps
        self.priority = priority  # asked for
        self.idle = False  # the writer thread runs in idle time
        self.beat = time.monotonic()  # the writer thread's last turn
        self.rescued = 0  # messages the asyncio thread wrote while the idle writer was starved
        self.stand_ins = 0  # times it began to
        self._stand_in_until = 0.0
        self._deadline: float | None = None
        self._all_in_at: float | None = None

    # -- the writer thread and its stand-in -----------------------------------------------------

    def start(self) -> None:
        self.beat = now = time.monotonic()
        self._deadline = None if self.timeout is None else now + self.timeout
        threading.Thread(target=self._thread, name="nashnet-recorder-writer", daemon=True).start()

    def _thread(self) -> None:
        if self.priority == "idle":
            try:
                os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))  # this thread only (Linux)
                self.idle = True
            except (AttributeError, OSError):  # no such policy here: a normal writer
                pass
        limit = self.BATCH_IDLE if self.idle else self.BATCH
        sleep, now = time.sleep, time.monotonic
        try:
            while True:
                self.beat = t = now()  # this thread got the CPU
                if t < self._stand_in_until:  # the stand-in has the record for now: stay out of its way
                    if self.done.is_set():
                        return
                    sleep(self.POLL_S)
                    continue
                with self.lock:
                    n = self._turn(limit)
                if n is None:
                    return
                if n < limit:  # else more is waiting: keep writing
                    sleep(self.POLL_S)  # the FIFO holds what arrives meanwhile (its capacity: fifo_capacity)
        except BaseException as e:
            self._failed(e)

    def watch(self) -> None:
        """Called every few tens of ms from the recorder's asyncio thread (normal priority).
        When the idle-time writer has had no CPU for STARVED_S, this thread writes in its place
        for a while, and the idle writer stays out (it would otherwise take the lock for turns
        that a busy machine lets it finish only slowly); each time that recurs the while doubles
        (STAND_IN_S, 2 STAND_IN_S, ...), so a machine kept busy leaves the record to this thread."""
        if not self.idle or self.done.is_set():
            return
        now = time.monotonic()
        if now >= self._stand_in_until:
            if now - self.beat <= self.STARVED_S:
                return
            self.stand_ins += 1
            self._stand_in_until = now + self.STAND_IN_S * 2 ** min(self.stand_ins - 1, 20)
        try:
            with self.lock:
                while True:
                    n = self._turn(self.BATCH, rescue=True)
                    if n is None or n < self.BATCH:
                        return
        except Exception as e:
            self._failed(e)

    def _failed(self, e: BaseException) -> None:
        self.error = e  # never lose the file: the caller closes it
        self.stopped_by = self.stopped_by or f"error: {e!r}"
        self.done.set()

    def _turn(self, limit: int, rescue: bool = False) -> int | None:
        """One turn of the writer, under the lock: write what waits (at most ``limit``), then see
        whether the run is over; None once it is (everything then written)."""
        if self.done.is_set():
            return None
        n = self._drain(limit)
        if rescue:
            self.rescued += n
        if n == limit:
            return n  # check the rest every batch only
        if self._should_stop(time.monotonic()):
            while self._drain(self.BATCH):
                pass
            self.done.set()
            return None
        if n == 0:
            self.writer.maybe_flush()
        return n

    def _should_stop(self, now: float) -> bool:
        if self._all_in_at is None and not self.report_keys and self.reported:
            self._all_in_at = now
        if self.finish_event.is_set():
            self.stopped_by = self.stopped_by or "stop"
        elif self._all_in_at is not None and now - self._all_in_at >= self.linger:
            self.stopped_by = "reports"
        elif self.stop_event.is_set():
            self.stopped_by = "stop"
        elif self._deadline is not None and now >= self._deadline:
            self.stopped_by = "timeout"
        elif self.idle_timeout is not None and now - self.last_message >= self.idle_timeout:
            self.stopped_by = "idle"
        else:
            return False
        return True

    def stats(self) -> dict:
        return {"priority": "idle" if self.idle else "normal", "rescued": self.rescued, "stand_ins": self.stand_ins}

    # -- draining ---------------------------------------------------------------------------

    def _write(self, key: str, data: bytes, t: int, batch: list) -> None:
        if key == self.tap_key:
            self._unpack_tap(key, data, t, batch)
            return
        self.writer.write(key, data, t)  # publish time: the message's stamp (the writer counts those without)
        batch.append((key, data, t))
        if key in self.report_keys:
            self.reported.append(self.report_keys.pop(key))

    def _unpack_tap(self, key: str, data: bytes, t_in: int, batch: list) -> None:
        rec = wire.safe_decode(data, self.tap_rejected, run=self.run_id, key=key)
        if type(rec) is not wire.Tap:
            return  # dropped and counted; the launcher's per-key counts then say what is missing
        self.taps += 1
        if rec.seq != self.tap_next:
            self.tap_gaps += rec.seq > self.tap_next
        self.tap_next = max(self.tap_next, rec.seq + 1)
        prefix = self.prefix
        if self.spool:
            self.writer.write(key, data, t_in)
            self.tap_counts.update(it[0] for it in rec.items)
            if self.sink is not None:  # a live view shows the items
                batch += [(prefix + suffix, item, t) for suffix, t, item in rec.items]
            self.tap_items += len(rec.items)
            return
        msgs = [(prefix + suffix, item, t) for suffix, t, item in rec.items]  # out/in only: never a report
        self.writer.write_many(msgs)
        batch += msgs
        self.tap_items += len(msgs)

    def counts(self) -> dict[str, int]:
        """Messages recorded by topic: the taps of a spool counted as the messages they carry."""
        counts = self.writer.counts
        if self.spool and self.tap_key is not None:
            counts.pop(self.tap_key, None)
            for suffix, n in self.tap_counts.items():
                topic = self.prefix + suffix
                counts[topic] = counts.get(topic, 0) + n
        return counts

    def tap_stats(self) -> dict:
        return {"messages": self.taps, "items": self.tap_items, "gaps": self.tap_gaps,
                "rejected": self.tap_rejected.as_dict()}

    def drain(self, limit: int | None = None) -> int:
        """Write what is waiting (at most ``limit`` messages); returns how many."""
        with self.lock:
            return self._drain(self.BATCH if limit is None else limit)

    def _drain(self, limit: int) -> int:
        batch: list = []
        n = 0
        if self.fifos:
            now = time.time_ns
            for fifo in self.fifos:
                recv = fifo.try_recv
                while n < limit:
                    try:
                        item = recv()
                    except door.Closed:  # undeclared and empty
                        break
                    if item is None:
                        break
                    if item is not False:  # False: a delete, taken
                        self._write(item[0], item[1], now(), batch)
                    n += 1
        else:
            buf = self.buf
            k = min(len(buf), limit)
            if k > self.max_backlog:
                self.max_backlog = k
            popleft = buf.popleft
            for _ in range(k):
                key, data, t = popleft()
                self._write(key, data, t, batch)
            n = k
        if n:
            if n > self.max_backlog:
                self.max_backlog = n
            if self.sink is not None:
                self.sink.feed(batch)
            self.last_message = time.monotonic()
        return n

    def drain_all(self) -> int:
        total = 0
        while True:
            n = self.drain()
            total += n
            if n == 0:
                return total


class _Fanout:
    """The writer thread's one sink: the live Rerun view (or None) and the live Foxglove one."""

    def __init__(self, rerun: Any, foxglove: Any) -> None:
        self.rerun, self.foxglove = rerun, foxglove

    def feed(self, batch: list) -> None:
        if self.rerun is not None:
            self.rerun.feed(batch)
        try:
            self.foxglove.feed(batch)
        except Exception as e:  # a live view is best-effort; the MCAP is the record
            self.foxglove.error = repr(e)


async def run_recorder(
    session: door.Session,
    keys: Keys,
    expect: Iterable[str],
    out_path: str | os.PathLike,
    metadata: Mapping[str, Mapping[str, str]] | None = None,
    rerun_sink: Any = None,
    *,
    attachments: Iterable[Any] = (),
    stop: asyncio.Event | threading.Event | None = None,
    timeout: float | None = None,
    idle_timeout: float | None = None,
    linger: float = 0.3,
    flush_interval: float = 0.5,
    fsync: bool = False,
    ready: asyncio.Event | None = None,
    publish_report: bool = True,
    declare_token: bool = True,
    receive: str = "fifo",
    fifo_capacity: int = 1 << 18,
    feed: str = "direct",
    encoding: str = "json",
    foxglove: Any = None,
    priority: str | None = None,
    signer: Any = None,
    json_at: str | None = None,
) -> RecorderResult:
    """Record everything under ``keys.all()`` into ``out_path`` until the run ends.

    expect:     roles (``player/<i>``, ``jammer``, ``launcher``) whose ``report`` ends the run.
    metadata:   MCAP metadata records {name: {key: str}} (see :func:`mcap_log.run_metadata`),
                written at once; ``attachments``: files / (name, bytes[, media type]) to attach.
    rerun_sink: a started :class:`nashnet.display.live.LiveSink` (or None); it is closed here.
    foxglove:   a :class:`nashnet.display.foxglove_live.FoxgloveSink` (or None): the live Foxglove
                WebSocket server, fed the same messages; it is stopped here (stats in the report).
    priority:   the writer thread's, ``normal`` or ``idle`` (None: NASHNET_RECORD_PRIORITY, default
                normal): see :class:`_Writer`.
    encoding:   the MCAP's message encoding, ``json`` (default) or ``msgpack`` (mcap_log.ENCODINGS).
    json_at:    for ``json``: ``close`` (None: NASHNET_RECORD_JSON_AT, default) writes the wire's
                bytes to :func:`spool_path` while the run is on and the JSON file from it when the
                run is over (:func:`export.convert`; the spool is then removed, or kept if that
                fails); ``live`` converts each message as it arrives, on the cores the players
                need while they step (docs/recording.md, "Cost").
    stop:       set it to stop early (the file is still closed cleanly).
    timeout:    give up waiting for reports after this many seconds (None: never).
    idle_timeout: stop when nothing has arrived for this long (None: never).
    ready:      set once the subscriber and the liveliness token are declared.
    receive:    ``fifo`` (default): a Zenoh FifoChannel of ``fifo_capacity`` samples that the
                writer thread drains (no GIL on the Zenoh thread; when full it holds the sender
                back instead of dropping); ``callback``: a callback appending to a deque.
                fifo takes less CPU a message (bench/bench_recorder.py).
                The receive time is taken when the writer takes the sample off the channel.
    feed:       ``direct`` (default): subscribe to ``P/**``; ``tap``: the run's jammer mirrors
                ``out/*`` and ``in/*`` on ``tap/jammer`` (``nashnet jammer --tap``), so subscribe
                to every other key kind and to the tap (:meth:`Keys.cold`); what each costs:
                docs/recording.md, "Cost" (bench/bench_floor.py --record).
    """
    t0 = time.monotonic()
    expect = [check_role(r) for r in expect]
    if feed not in ("direct", "tap"):
        raise ValueError(f"feed must be 'direct' or 'tap', not {feed!r}")
    if receive not in ("fifo", "callback"):
        raise ValueError(f"receive must be 'fifo' or 'callback', not {receive!r}")
    json_at = settings.get().record_json_at if json_at is None else json_at
    if json_at not in ("close", "live"):
        raise ValueError(f"json_at must be 'close' or 'live', not {json_at!r}")
    out_path = os.fspath(out_path)
    attachments = list(attachments)  # the spool's writer and the JSON record's both take them
    spool = spool_path(out_path) if encoding == "json" and json_at == "close" else None
    # signer: the recorder's credentials (signing.py); a spool is signed when it becomes the record
    writer = McapLogWriter(spool or out_path, metadata or {}, attachments, flush_interval=flush_interval,
                           fsync=fsync, encoding="msgpack" if spool else encoding,
                           signer=None if spool else signer)
    if foxglove is not None:  # the live Foxglove view is fed beside the live Rerun one
        rerun_sink = _Fanout(rerun_sink, foxglove)
    subs, wt = _listen(session, keys, writer, {keys.report(r): r for r in expect}, rerun_sink,
                       feed=feed, receive=receive, fifo_capacity=fifo_capacity, spool=spool is not None,
                       priority=settings.get().record_priority if priority is None else priority,
                       timeout=timeout, idle_timeout=idle_timeout, linger=linger)
    token = door.declare_alive(session, keys, ROLE) if declare_token else None
    if ready is not None:
        ready.set()
    await _record(wt, stop)
    missing = [r for r in expect if r not in wt.reported]
    data = _report_data(wt, keys, out_path, missing, feed, foxglove)
    if publish_report:
        await _publish_report(session, keys, wt, data)
    for sub in subs:
        try:
            sub.undeclare()
        except Exception:
            pass
    wt.drain_all()
    live_stats = _close_live(rerun_sink.rerun if foxglove is not None else rerun_sink)
    counts = wt.counts()
    writer.close(counts=counts)
    no_stamp = writer.unstamped  # as the messages arrived (the JSON record keeps their stamps)
    if spool is not None:  # the run is over: now the JSON record, off the players' cores
        try:
            writer, data["json_at_close"] = _json_from_spool(spool, out_path, metadata, attachments, signer, counts)
            no_stamp = data["json_at_close"]["no_stamp"]  # the taps' items were not looked at before
        except Exception as e:  # the disk filled, say: the spool is the record, and says so
            data["error"] = f"the JSON record was not made ({e}); the run's record is {spool}"
            out_path = spool
    if writer.signature_error:  # the file is sound, but nothing will show who wrote it: say so
        print(f"nashnet recorder: {out_path} is unsigned: {writer.signature_error}", file=sys.stderr, flush=True)
    if token is not None:
        try:
            token.undeclare()
        except Exception:
            pass
    if wt.error is not None and not isinstance(wt.error, Exception):
        raise wt.error  # KeyboardInterrupt, SystemExit: after the file was closed
    return RecorderResult(
        path=out_path, counts=dict(sorted(counts.items())), total=sum(counts.values()), reported=list(wt.reported),
        missing=missing, stopped_by=wt.stopped_by, no_stamp=no_stamp, max_backlog=wt.max_backlog,
        seconds=time.monotonic() - t0, file_size=os.path.getsize(out_path), flushes=writer.flushes,
        live=live_stats, data=data)


def _listen(session, keys: Keys, writer: McapLogWriter, report_keys: dict, sink, *, feed: str, receive: str,
            fifo_capacity: int, timeout, idle_timeout, linger, spool: bool, priority: str) -> tuple[list, _Writer]:
    """The subscriptions (``feed``: everything, or the cold keys and the jammer's tap) and the
    writer thread that drains them (``receive``: from Zenoh FIFOs, or a callback's deque)."""
    exprs = keys.cold() if feed == "tap" else [keys.all()]
    kw = dict(keys=keys, tap=feed == "tap", spool=spool, priority=priority)
    if receive == "fifo":
        subs = [door.subscribe_fifo(session, e, fifo_capacity) for e in exprs]
        return subs, _Writer(writer, report_keys, sink, timeout, idle_timeout, linger, fifos=subs, **kw)
    buf: collections.deque = collections.deque()
    append, now = buf.append, time.time_ns

    def on_put(key: str, payload: bytes) -> None:  # Zenoh thread: minimal work
        append((key, payload, now()))

    subs = [door.subscribe(session, e, on_put) for e in exprs]
    return subs, _Writer(writer, report_keys, sink, timeout, idle_timeout, linger, buf=buf, **kw)


async def _record(wt: _Writer, stop) -> None:
    """Until the writer thread is done (every report in, a stop, a timeout), watching over it."""
    wt.start()
    try:
        while not wt.done.is_set():
            if stop is not None and stop.is_set():
                wt.stop_event.set()
            wt.watch()
            await asyncio.sleep(0.02)
    except asyncio.CancelledError:
        wt.finish_event.set()
        wt.done.wait(10)
        raise
    finally:
        if not wt.done.is_set():
            wt.finish_event.set()
            wt.done.wait(10)


def _report_data(wt: _Writer, keys: Keys, out_path: str, missing: list, feed: str, foxglove) -> dict[str, Any]:
    """What ``report/recorder`` carries: the per-key counts the launcher checks against the others'."""
    counts = wt.counts()
    out_prefix = keys.prefix + "/out/"
    return {
        "counts": dict(sorted(counts.items())),
        "total": sum(counts.values()),
        "est_out": sum(n for k, n in counts.items() if k.startswith(out_prefix)),
        "path": os.path.abspath(out_path),
        "stopped_by": wt.stopped_by,
        "missing_reports": missing,
        "no_stamp": wt.writer.unstamped,
        "max_backlog": wt.max_backlog,
        "error": None if wt.error is None else repr(wt.error),
        "feed": feed,
        "writer": wt.stats(),
        **({"tap": wt.tap_stats()} if feed == "tap" else {}),
        # the run is over: the live Foxglove server stops, and says what it served
        **({"foxglove": foxglove.close()} if foxglove is not None else {}),
    }


async def _publish_report(session, keys: Keys, wt: _Writer, data: dict) -> None:
    own = keys.report(ROLE)
    try:
        door.put(session, own, wire.Report(keys.run, ROLE, data).encode())
    except Exception:
        pass
    # our own report comes back through the subscriber (same session): record it too
    deadline = time.monotonic() + 0.5
    while time.monotonic() < deadline and wt.counts().get(own, 0) == 0:
        wt.drain_all()
        await asyncio.sleep(0.005)


def _close_live(rerun_sink) -> dict | None:
    if rerun_sink is None:
        return None
    try:
        return rerun_sink.close()
    except Exception as e:  # the live view is best-effort; the MCAP is the record
        return {"error": repr(e)}


def spool_path(out_path: str) -> str:
    """Where a json record's wire bytes wait while the run is on: ``X.mcap`` -> ``X.msgpack.mcap``
    (what ``nashnet export`` turns into ``X.json.mcap`` if the recorder was stopped before)."""
    stem = out_path[:-5] if out_path.endswith(".mcap") else out_path
    return stem + ".msgpack.mcap"


def _json_from_spool(spool: str, out_path: str, metadata, attachments, signer,
                     counts: Mapping[str, int]) -> tuple[McapLogWriter, dict[str, Any]]:
    """``spool`` (closed, msgpack) -> ``out_path`` (json, signed), then the spool is removed. A
    conversion that fails or does not write every message keeps the spool and raises."""
    from .export import convert

    t0 = time.monotonic()
    log, w, no_stamp = convert(spool, out_path, "json", signer=signer, metadata=metadata or {},
                               attachments=list(attachments))
    if w.counts != dict(counts) or not log.closed_cleanly:
        raise RuntimeError(f"{out_path}: the JSON record holds {sum(w.counts.values())} of the "
                           f"{sum(counts.values())} messages of {spool} (kept; nashnet export converts it)"
                           + ("" if log.closed_cleanly else f": {log.error}"))
    os.unlink(spool)
    return w, {"seconds": round(time.monotonic() - t0, 3), "messages": w.messages, "raw": w.raw_messages,
               "no_stamp": no_stamp}


# -- command line -----------------------------------------------------------------------------


def add_recorder_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The flags of ``nashnet recorder``: those every nashnet process has (``--scenario``, ``--run``,
    ``--start-timeout``, ``--json`` and Zenoh's own flags, from ``nashnet.runtime.node``) and its own."""
    try:
        from nashnet.runtime.node import add_common_args
    except ImportError:  # pragma: no cover - the runtime is part of the package
        add_common_args = None
    if add_common_args is not None:
        add_common_args(parser, "recorder")
    else:  # pragma: no cover
        from nashnet.runtime.zconf import add_zenoh_args

        parser.add_argument("--run", default=settings.get().run, help="run id")
        parser.add_argument("--scenario", default=settings.get().scenario, help="scenario file")
        parser.add_argument("--start-timeout", type=float, default=60.0)
        parser.add_argument("--json", action="store_true", help="print one JSON object instead of a summary")
        add_zenoh_args(parser)
    parser.add_argument("--out", required=True, metavar="FILE.mcap", help="MCAP file to write")
    parser.add_argument("--expect", action="append", default=[], metavar="ROLE",
                        help="role whose report ends the run (repeatable): player/<i>, jammer, launcher")
    parser.add_argument("--players", type=int, default=None, metavar="N",
                        help="shorthand for --expect player/1 ... --expect player/N")
    parser.add_argument("--metadata", metavar="FILE.json",
                        help="more metadata records, a JSON object {name: {key: value}} (values become strings)")
    parser.add_argument("--rerun", nargs="+", default=["none"], metavar="MODE",
                        help="live view: none | spawn | save [FILE.rrd] (default: beside the MCAP) | connect [URL] "
                             "(default none)")
    parser.add_argument("--timeout", type=float, default=None, metavar="S",
                        help="stop after S seconds even if some reports are missing")
    parser.add_argument("--idle-timeout", type=float, default=None, metavar="S",
                        help="stop after S seconds without any message")
    parser.add_argument("--linger", type=float, default=0.3, metavar="S",
                        help="keep recording S seconds after the last expected report (default 0.3)")
    parser.add_argument("--flush-interval", type=float, default=0.5, metavar="S",
                        help="close a chunk at least this often (default 0.5 s)")
    parser.add_argument("--receive", choices=["fifo", "callback"], default="fifo",
                        help="how samples reach the writer thread (default fifo: a Zenoh FifoChannel)")
    parser.add_argument("--feed", choices=["direct", "tap"], default="direct",
                        help="direct (default): subscribe to the whole run; tap: take out/* and in/* from the "
                             "jammer's mirror (start the jammer with --tap), which spares every hot put a "
                             "second destination")
    parser.add_argument("--fsync", action="store_true", help="fsync at every flush (survive power loss too)")
    parser.add_argument("--foxglove", nargs="?", type=int, const=8765,  # `nashnet run --foxglove` asks by the env
                        default=settings.get().record_foxglove, metavar="PORT",
                        help="serve the run live to Foxglove / Lichtblick over a Foxglove WebSocket server "
                             "(foxglove-sdk) on PORT (default 8765; 0: any free port)")
    parser.add_argument("--foxglove-host", default="127.0.0.1", metavar="HOST",
                        help="interface of the Foxglove server (default 127.0.0.1)")
    parser.add_argument("--encoding", choices=["json", "msgpack"], default=settings.get().record_encoding,
                        help="the MCAP's message encoding: json (default; a JSON Schema per record kind, what Foxglove, "
                             "Lichtblick and MCAP readers decode) or msgpack (the wire's bytes, the format before 0.2; "
                             "nashnet replay reads both)")
    return parser


def _load_metadata(args: argparse.Namespace) -> tuple[dict[str, dict[str, str]], list[LogAttachment]]:
    md: dict[str, dict[str, str]] = {}
    atts: list[LogAttachment] = []
    md.update(run_metadata(run=args.run, versions=package_versions()))
    if args.scenario:
        with open(args.scenario, "rb") as f:
            raw = f.read()
        text = raw.decode("utf-8", errors="replace")
        md.update(run_metadata(scenario_text=text, scenario_path=os.path.abspath(args.scenario)))
        md.update(_scenario_facts(args.scenario))
        atts.append(LogAttachment(os.path.basename(args.scenario), raw, "application/toml",
                                  os.stat(args.scenario).st_mtime_ns, time.time_ns()))
    if args.metadata:
        with open(args.metadata) as f:
            extra = json.load(f)
        for name, rec in extra.items():
            md[str(name)] = {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in rec.items()}
    return md, atts


def _scenario_facts(path: str) -> dict[str, dict[str, str]]:
    """NE, graph and algorithm of a scenario file, best effort (the launcher may pass them instead)."""
    try:
        from nashnet.core import scenario as sc

        s = sc.load(path)
    except Exception:
        return {}
    out: dict[str, dict[str, str]] = {}
    try:
        alg = dict(s.raw.get("algorithm", {}))
        alg.setdefault("kind", getattr(s.law, "kind", "resilient"))
        alg.setdefault("step", getattr(s.law, "h", None))
        out.update(run_metadata(n_players=s.N, edges=s.edge_index(), algorithm={k: v for k, v in alg.items() if v is not None}))
    except Exception:
        pass
    try:
        out.update(run_metadata(ne=[float(v) for v in s.x_star]))
    except Exception:
        pass
    try:
        out.update(run_metadata(schedule=s.schedule.to_dict().get("intervals", [])))
    except Exception:
        pass
    return out


def recorder_argv(run: str, out: str, expect: Sequence[str], *, connect: Sequence[str] = (), listen: Sequence[str] = (),
                  scenario: str | None = None, metadata: str | None = None, rerun: Sequence[str] = ("none",),
                  timeout: float | None = None, python: str | None = None, extra: Sequence[str] = ()) -> list[str]:
    """argv that starts the recorder as a subprocess (``python -m nashnet.recorder.process ...``)."""
    argv = [python or sys.executable, "-m", "nashnet.recorder.process", "--run", run, "--out", os.fspath(out)]
    for r in expect:
        argv += ["--expect", r]
    for e in connect:
        argv += ["-e", e]
    for e in listen:
        argv += ["-l", e]
    if scenario:
        argv += ["--scenario", os.fspath(scenario)]
    if metadata:
        argv += ["--metadata", os.fspath(metadata)]
    argv += ["--rerun", *rerun]
    if timeout is not None:
        argv += ["--timeout", str(timeout)]
    argv += list(extra)
    return argv


def recorder_main(args: argparse.Namespace) -> int:
    """Run ``nashnet recorder`` with parsed ``args``; returns the exit code."""
    from nashnet.runtime.orphan import watch
    from nashnet.runtime.node import COORDINATOR, linger_for_coordinator
    from nashnet.runtime.tuning import before_session, session_config
    from nashnet.runtime.zconf import config_from_args

    watch("recorder")  # a child of `nashnet run` stops (closing its MCAP) when its launcher is gone

    from nashnet.display.live import LiveSink, parse_rerun_spec

    try:
        keys = Keys(args.run)
        expect = list(args.expect)
        if args.players:
            expect += [f"player/{i}" for i in range(1, args.players + 1) if f"player/{i}" not in expect]
        for r in expect:
            check_role(r)
        mode, target = parse_rerun_spec(args.rerun)
        if mode == "save" and not target:
            target = os.path.splitext(args.out)[0] + ".rrd"
        md, atts = _load_metadata(args)
        conf = config_from_args(args)
        # the recorder signs its file with its own run certificate (recorder/signing.py); a run
        # without credentials (--insecure) writes an unsigned file, and replay --check says so
        from nashnet.runtime import credentials as _cr

        cred_path = getattr(args, "credentials", None)
        signer = _cr.load(cred_path) if cred_path else None
        signer = signer if signer is not None and signer.role == ROLE else None
        if args.foxglove is not None:
            from nashnet.display.foxglove_live import available

            why = available()
            if why:
                raise ValueError(f"--foxglove: {why}")
            if not 0 <= args.foxglove <= 65535:
                raise ValueError(f"--foxglove {args.foxglove}: a port is 0..65535")
            from nashnet.display.foxglove_live import FoxgloveSink

            try:
                fox = FoxgloveSink(args.foxglove, args.foxglove_host, run=args.run)
            except Exception as e:  # the port in use, an address not of this host
                raise ValueError(f"--foxglove {args.foxglove}: the Foxglove server did not start on "
                                 f"{args.foxglove_host}:{args.foxglove} ({e}); pick another port, or 0 for any") from None
            print(f"recorder: Foxglove WebSocket server on ws://{fox.host}:{fox.port}", file=sys.stderr, flush=True)
        else:
            fox = None
    except (ValueError, OSError) as e:
        print(f"nashnet recorder: {e}", file=sys.stderr)
        return 2

    async def go() -> RecorderResult:
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, stop.set)
            except (NotImplementedError, RuntimeError):
                pass
        sink = None
        if mode != "none":
            sink = LiveSink(mode, target, md, run=args.run)
            sink.start()
        session_config(conf)
        before_session(None)
        with door.session(conf) as session:
            gone_event = asyncio.Event()

            def on_coordinator(key: str, alive: bool) -> None:  # Zenoh thread
                if alive:
                    coordinator_seen.append(key)
                else:  # the coordinator failed or was stopped: nobody waits for the rest
                    coordinator_gone.append(key)
                    loop.call_soon_threadsafe(stop.set)
                    loop.call_soon_threadsafe(gone_event.set)

            watch = door.watch_alive(session, keys.alive(COORDINATOR), on_coordinator, history=True)
            try:
                res = await run_recorder(session, keys, expect, args.out, md, sink, attachments=atts, stop=stop,
                                         timeout=args.timeout, idle_timeout=args.idle_timeout, linger=args.linger,
                                         flush_interval=args.flush_interval, fsync=args.fsync, receive=args.receive,
                                         feed=args.feed, encoding=args.encoding, foxglove=fox, signer=signer)
                _print_result(res, args.json, bool(coordinator_gone))
                if args.exit_with_coordinator and coordinator_seen and not stop.is_set():
                    await linger_for_coordinator(gone_event)  # the coordinator exits first
                return res
            finally:
                watch.undeclare()

    coordinator_gone: list[str] = []
    coordinator_seen: list[str] = []

    res = asyncio.run(go())
    if res.data.get("error"):
        return 1
    return 0 if not res.missing else 1


def _print_result(res: RecorderResult, as_json: bool, coordinator_gone: bool) -> None:
    """What the recorder prints at its end (before any --exit-with-coordinator wait: compose
    stops following a service's output once the coordinator has exited)."""
    if as_json:
        print(json.dumps(res.as_dict(), sort_keys=True), flush=True)
    else:
        print(f"recorder: {res.total} messages on {len(res.counts)} keys -> {res.path} ({res.file_size} bytes) "
              f"in {res.seconds:.2f} s; stopped by {res.stopped_by}")
        if res.missing:
            print(f"  no report from: {', '.join(res.missing)}")
        if res.live:
            print(f"  live: {res.live}")
        sys.stdout.flush()
    if res.missing and coordinator_gone:
        print("nashnet recorder: error: stopped: the coordinator (launcher) went away before every report "
              f"was in (missing: {', '.join(res.missing)}); the file is closed", file=sys.stderr)
    if res.data.get("error"):
        print(f"nashnet recorder: writer failed: {res.data['error']}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="nashnet recorder", description="Record a nashnet run to MCAP.")
    add_recorder_args(parser)
    return recorder_main(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
