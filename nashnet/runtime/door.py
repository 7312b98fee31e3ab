"""The door to Zenoh: with :mod:`zconf` (which builds a session's Config), the only module that
imports zenoh. Everything nashnet does on the network goes through here, in terms of keys (str)
and payloads (bytes): open a session, subscribe (on Zenoh's thread, through a FIFO, or onto the
asyncio loop), publish without loss, hold and watch liveliness tokens, wait at the start
barrier. Another transport replaces this module and zconf; the roles do not change.

* :func:`session` / :func:`open_session`: a session (a context manager, or one its owner closes).
* :func:`subscribe`: ``fn(key, payload)`` for each put, on a Zenoh thread (the hot path);
  :func:`subscribe_fifo`: the samples wait in Zenoh (Rust, no GIL) for a thread of ours to take
  them (:class:`Fifo`); :class:`AsyncSubscriber`: handed to the asyncio loop.
* :func:`declare_alive` / :func:`wait_for_roles`: every participant declares a liveliness
  token on ``P/alive/<role>``; ``wait_for_roles`` returns once a token exists for every
  wanted role. It declares a liveliness subscriber (with history) *before* it queries the
  existing tokens, so a token that appears between the two is not missed.
  :func:`watch_alive`: calls back as tokens come and go.
* :func:`declare_block_publisher` / :func:`put`: ``CongestionControl.BLOCK`` (the default DROP
  loses messages silently when a queue is full); ``express`` off by default (it was measured
  not to lower latency, see :data:`EXPRESS_DEFAULT`).
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import zenoh

from nashnet.core.keys import Keys

__all__ = [
    "Session",
    "Closed",
    "session",
    "open_session",
    "subscribe",
    "subscribe_fifo",
    "Fifo",
    "watch_alive",
    "put",
    "close",
    "zid",
    "BarrierTimeout",
    "declare_alive",
    "wait_for_roles",
    "AsyncSubscriber",
    "declare_block_publisher",
    "wait_matching",
    "EXPRESS_DEFAULT",
]

Session = zenoh.Session  # for annotations: what open_session returns
Closed = zenoh.ZError  # what a FIFO raises once it is undeclared and drained


def open_session(conf: Any) -> Session:
    """A session on ``conf`` (a zconf-built Config) that its owner closes."""
    return zenoh.open(conf)


@contextlib.contextmanager
def session(conf: Any) -> Iterator[Session]:
    """``with door.session(conf) as s:``, closed on the way out."""
    s = zenoh.open(conf)
    try:
        yield s
    finally:
        s.close()


def subscribe(session: Session, key_expr: str, fn: Callable[[str, bytes], Any], *,
              on_delete: Callable[[str], Any] | None = None) -> Any:
    """``fn(key, payload)`` for each put on ``key_expr``, on a Zenoh thread (lock what it
    shares); ``on_delete(key)`` for each delete, else deletes are ignored. Returns the
    subscriber (``undeclare()`` it, or let the session's close do it)."""
    put_kind = _PUT
    if "*" in key_expr:
        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind == put_kind:
                fn(str(sample.key_expr), sample.payload.to_bytes())
            elif on_delete is not None:
                on_delete(str(sample.key_expr))
    else:  # one key: no string built per sample
        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind == put_kind:
                fn(key_expr, sample.payload.to_bytes())
            elif on_delete is not None:
                on_delete(key_expr)
    return session.declare_subscriber(key_expr, _Callback(on_sample, indirect=False))


class Fifo:
    """A subscriber whose samples wait in Zenoh (Rust: Zenoh's thread never takes the GIL) until
    a thread of ours takes them. When full, Zenoh holds the sender back instead of dropping."""

    def __init__(self, session: Session, key_expr: str, capacity: int):
        self._sub = session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(capacity))
        self._recv, self._try_recv = self._sub.handler.recv, self._sub.handler.try_recv

    def recv(self) -> tuple[str, bytes] | bool:
        """The next ``(key, payload)``, waiting without the GIL; False for a delete (taken, not a
        put). Raises :data:`Closed` once undeclared and drained."""
        return self._pair(self._recv())

    def try_recv(self) -> tuple[str, bytes] | None | bool:
        """As :meth:`recv`, without waiting: None when nothing waits."""
        smp = self._try_recv()
        return None if smp is None else self._pair(smp)

    @staticmethod
    def _pair(smp: Any) -> tuple[str, bytes] | bool:
        if smp.kind == _PUT:
            return str(smp.key_expr), smp.payload.to_bytes()
        return False

    def undeclare(self) -> None:
        self._sub.undeclare()


def subscribe_fifo(session: Session, key_expr: str, capacity: int) -> Fifo:
    return Fifo(session, key_expr, capacity)


def watch_alive(session: Session, key_expr: str, on_change: Callable[[str, bool], Any], *,
                history: bool = False) -> Any:
    """``on_change(key, alive)`` on a Zenoh thread as liveliness tokens on ``key_expr`` appear
    (True) and go (False); ``history``: also those that exist already."""
    def on_sample(sample: zenoh.Sample) -> None:
        on_change(str(sample.key_expr), sample.kind == _PUT)

    return session.liveliness().declare_subscriber(key_expr, _Callback(on_sample, indirect=False),
                                                   history=history)


def close(session: Session) -> None:
    session.close()


def put(session: Session, key: str, payload: bytes) -> None:
    """One message on ``key``, held back rather than dropped when a queue is full."""
    session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)


def zid(session: Session) -> str:
    return str(session.info.zid())


EXPRESS_DEFAULT = False
"""``express=True`` does not lower latency here but cuts pipelined throughput by half or more
(bench/bench_zenoh_floor.py; the numbers in docs/performance.md), so publishers keep Zenoh's
batching."""

_PUT = zenoh.SampleKind.PUT
_Callback = zenoh.handlers.Callback


class BarrierTimeout(TimeoutError):
    """Raised by :func:`wait_for_roles`; ``missing`` lists the roles without a token."""

    def __init__(self, missing: Iterable[str], timeout: float, run: str | None = None, kind: str = "alive"):
        self.missing = sorted(missing)
        self.timeout = timeout
        where = f" of run {run}" if run else ""
        what = ("still missing" if kind == "alive" else
                "not ready (each still waits for the tokens of peers it exchanges data with)")
        super().__init__(f"start barrier{where} timed out after {timeout:g} s; {what}: {', '.join(self.missing)}")


def declare_alive(session: zenoh.Session, keys: Keys, role: str) -> zenoh.LivelinessToken:
    """Declare the liveliness token ``P/alive/<role>``; keep it referenced while alive.

    Declare it *after* your subscribers and publishers, so that whoever sees the token
    can rely on them being declared.
    """
    return session.liveliness().declare_token(keys.alive(role))


def declare_ready(session: zenoh.Session, keys: Keys, role: str) -> zenoh.LivelinessToken:
    """Declare ``P/ready/<role>``: this participant has seen the tokens of every peer it
    exchanges data with (``wait_for_roles``), so it may be started (docs/protocol.md, "Start-up")."""
    return session.liveliness().declare_token(keys.ready(role))


def _safe_call(loop: asyncio.AbstractEventLoop, fn: Callable, *args: Any) -> None:
    try:
        loop.call_soon_threadsafe(fn, *args)
    except RuntimeError:  # loop closed: the process is shutting down
        pass


async def wait_for_roles(session: zenoh.Session, keys: Keys, roles: Iterable[str],
                         timeout: float, kind: str = "alive") -> set[str]:
    """Return (the set of roles) once a liveliness token exists for every role in ``roles``:
    ``P/alive/<role>`` (``kind="alive"``) or ``P/ready/<role>`` (``kind="ready"``).

    A token that disappears before all are present no longer counts. Raises
    :class:`BarrierTimeout` (a TimeoutError naming the missing roles) after ``timeout`` s.

    The subscriber's events alone can be wrong: measured here (zenoh 1.10), a token undeclared
    just as the subscriber is declared can come in its history and its DELETE never follow. So
    a fresh liveliness query settles every token that has had no event since the query went
    out: while waiting (every ``_REQUERY_S``) and once more before returning.
    """
    loop = asyncio.get_running_loop()
    token, any_token = (keys.alive, keys.alive_any()) if kind == "alive" else (keys.ready, keys.ready_any())
    want = {token(r): r for r in roles}  # validates the roles
    if not want:
        return set()
    present: set[str] = set()
    last_event: dict[str, float] = {}  # key -> loop time of its last subscriber event
    changed = asyncio.Event()

    def on_event(key: str, alive: bool) -> None:  # on the loop
        role = want.get(key)
        if role is None:
            return
        last_event[key] = loop.time()
        if alive:
            present.add(role)
        else:
            present.discard(role)
        changed.set()

    def on_sample(sample: zenoh.Sample) -> None:  # zenoh thread
        _safe_call(loop, on_event, str(sample.key_expr), sample.kind == _PUT)

    lv = session.liveliness()

    async def settle(wait: float) -> None:
        """Query the tokens; each wanted key with no event since the query is what it says."""
        asked, seen, over = loop.time(), set(), loop.create_future()

        def on_reply(reply: zenoh.Reply) -> None:  # zenoh thread
            sample = reply.ok
            if sample is not None:
                _safe_call(loop, seen.add, str(sample.key_expr))

        def on_end() -> None:  # zenoh thread, after the last reply
            _safe_call(loop, lambda: over.done() or over.set_result(None))

        lv.get(any_token, _Callback(on_reply, on_end, indirect=False), timeout=max(0.1, min(wait, 10.0)))
        try:
            await asyncio.wait_for(over, wait + 0.5)
        except TimeoutError:
            return  # no answer in time: nothing learnt
        for key, role in want.items():
            if last_event.get(key, -1.0) < asked:
                (present.add if key in seen else present.discard)(role)

    sub = lv.declare_subscriber(any_token, _Callback(on_sample, indirect=False), history=True)
    try:
        deadline = loop.time() + timeout
        await settle(max(0.1, min(timeout, 2.0)))  # a query nobody finishes must not hold the barrier
        while True:
            left = deadline - loop.time()
            if len(present) == len(want):
                await settle(max(0.1, min(left, 2.0)))  # confirm: a stale history event must not start a run
                if len(present) == len(want):
                    return set(present)
                left = deadline - loop.time()
            if left <= 0:
                raise BarrierTimeout(set(want.values()) - present, timeout, keys.run, kind)
            changed.clear()
            try:
                await asyncio.wait_for(changed.wait(), min(_REQUERY_S, left))
            except TimeoutError:
                await settle(max(0.1, min(deadline - loop.time(), 2.0)))
    finally:
        sub.undeclare()


_REQUERY_S = 0.25  # while waiting, how often the tokens are queried afresh


class AsyncSubscriber:
    """A Zenoh subscriber feeding an asyncio loop.

    With ``handler=None`` the samples go to an unbounded ``asyncio.Queue`` (``await
    sub.get()`` or ``async for key, payload in sub``); otherwise ``handler(key, payload)``
    (or ``handler(key, payload, recv_ns)`` with ``with_time=True``) is called on the loop,
    in arrival order. ``payload`` is ``bytes``; ``recv_ns`` is ``time.time_ns()`` taken on
    the Zenoh thread when the sample arrived. DELETE samples are ignored. Must be created
    from the loop's thread (or pass ``loop``); ``close()`` undeclares.
    """

    def __init__(self, session: zenoh.Session, key_expr: str,
                 handler: Callable[..., Any] | None = None, *,
                 loop: asyncio.AbstractEventLoop | None = None, with_time: bool = False):
        self.key_expr = key_expr
        self.loop = loop if loop is not None else asyncio.get_running_loop()
        self.queue: asyncio.Queue | None = None
        call = self.loop.call_soon_threadsafe
        put = _PUT
        now = time.time_ns
        if handler is None:
            self.queue = asyncio.Queue()
            deliver = self.queue.put_nowait

            def on_sample(sample: zenoh.Sample) -> None:
                if sample.kind == put:
                    item = (str(sample.key_expr), sample.payload.to_bytes())
                    if with_time:
                        item += (now(),)
                    try:
                        call(deliver, item)
                    except RuntimeError:  # loop closed
                        pass
        else:
            def on_sample(sample: zenoh.Sample) -> None:
                if sample.kind == put:
                    try:
                        if with_time:
                            call(handler, str(sample.key_expr), sample.payload.to_bytes(), now())
                        else:
                            call(handler, str(sample.key_expr), sample.payload.to_bytes())
                    except RuntimeError:  # loop closed
                        pass

        self._sub = session.declare_subscriber(key_expr, _Callback(on_sample, indirect=False))
        self._closed = False

    async def get(self) -> tuple:
        """The next ``(key, payload)`` (or ``(key, payload, recv_ns)``); queue mode only."""
        if self.queue is None:
            raise RuntimeError("AsyncSubscriber has a handler; there is no queue to get from")
        return await self.queue.get()

    def __aiter__(self) -> "AsyncSubscriber":
        return self

    async def __anext__(self) -> tuple:
        if self._closed and (self.queue is None or self.queue.empty()):
            raise StopAsyncIteration
        return await self.get()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                self._sub.undeclare()
            except Exception:  # session already closed
                pass

    def __enter__(self) -> "AsyncSubscriber":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    async def __aenter__(self) -> "AsyncSubscriber":
        return self

    async def __aexit__(self, *exc: Any) -> None:
        self.close()


def declare_block_publisher(session: zenoh.Session, key: str, *, express: bool = EXPRESS_DEFAULT,
                            priority: zenoh.Priority | None = None) -> zenoh.Publisher:
    """A publisher on ``key`` with ``CongestionControl.BLOCK`` (never drops in a full queue).

    ``express=True`` sends each message in its own batch (no waiting for batching);
    off by default, see :data:`EXPRESS_DEFAULT`.
    """
    kw: dict[str, Any] = {"congestion_control": zenoh.CongestionControl.BLOCK, "express": express}
    if priority is not None:
        kw["priority"] = priority
    return session.declare_publisher(key, **kw)


async def wait_matching(publisher: zenoh.Publisher, timeout: float, poll: float = 0.005) -> None:
    """Wait until ``publisher`` has a matching subscriber (else TimeoutError).

    Note: zenoh 1.10's ``Publisher.matching_status`` returns a ``MatchingStatus`` object
    (always truthy), not a bool as its type stub says: read ``.matching``.
    """
    deadline = time.monotonic() + timeout
    while not publisher.matching_status.matching:
        if time.monotonic() >= deadline:
            raise TimeoutError(f"no subscriber matched {publisher.key_expr} within {timeout:g} s")
        await asyncio.sleep(poll)
