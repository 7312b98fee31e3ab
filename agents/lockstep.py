"""The lockstep player (``[runtime] mode = "lockstep"``): the simulator's semantics over Zenoh.

Step k+1 starts when step k's estimate from every in-neighbour is in, or known lost -- a
carrier ``jam`` notice (detection = carrier) or the deadline (detection = timeout). The step
is taken on the Zenoh thread that delivered the last input (under the lock): no event-loop hop
on the hot path. Asyncio keeps the lifecycle and the deadlines.

The hot path is one bundle a step from the jammer with every in-edge of the current step in
it: ``_on_bundle`` -> ``_take_whole`` -> ``_finish_step``, with no mode test on the way. Anything
else (a bundle for a later step, a partial one, an estimate straight from ``out/<j>``) goes one
input at a time through ``_deliver``, which also refuses what no genuine sender sends (a step
beyond the run, too far ahead, or a second message for a step already delivered).

State of its own: the current step's inputs (``got``/``up``/``rows``/``n_got``, ``atk``),
inputs for later steps (``ahead``, ``atk_ahead``), a ring of what each in-edge delivered for the
last ``RING`` steps (to tell a replayed copy from a conflicting one), and with timeout
detection the deadlines and which steps were taken as lost.
"""
from __future__ import annotations

import asyncio
import time
from itertools import repeat

from .. import settings
from ..core.floatstep import float_step
from ..core.games import UserCodeError
from .base import MAX_LOST_LISTED, RING, RING_MASK, Player, _text_keys

_UNKNOWN = object()  # a ring slot with no input of that step (timeout: taken as lost)
STALL_TIMEOUT_S = settings.get().stall_timeout  # lockstep+carrier never hangs


class LockstepPlayer(Player):
    MODE = "lockstep"

    def __init__(self, node, scenario, i: int, detection: str, jammer: bool, deadline_s: float):
        super().__init__(node, scenario, i, detection, jammer)
        self.deadline_s = deadline_s
        self.fast = float_step(self.rule, scenario.game, self.n)
        if self.fast is not None:
            self.x = tuple(self.x.tolist())
        m = self.m
        self.running = False  # set at start; deliveries before it are kept
        # The current step's inputs, as plain Python (cheaper per delivery than numpy scalars):
        self.got = bytearray(m)  # 1: something (data or notice) arrived for the current step
        self.up = bytearray(m)  # 1: ... and it was data
        self.n_got = 0  # = sum(got), kept by hand: it is asked on every delivery
        self.zero_row = bytes(8 * self.n)
        self.rows = [self.zero_row] * m  # the current step's estimates' bytes (zeros: none)
        self.atk = False  # the jammer announced "some channel denied" for the current step
        self.atk_ahead: set[int] = set()  # ... for later steps (their bundles came early)
        self.ahead: dict[int, list] = {}  # deliveries for later steps (a neighbour ran ahead): (c, x)
        # what each in-edge delivered for step k (bytes, None for a jam notice), at k & RING_MASK:
        # a second message for a step taken is a harmless copy if it is the same, and a second
        # sender on the key (conflict) if not
        self.ring = [[_UNKNOWN] * RING for _ in range(m)]
        self.c_late = {j: 0 for j in self.senders}
        self.lost_steps = {j: [] for j in self.senders}  # timeout: which steps were taken as lost
        self.lost_pending = [set() for _ in range(m)]  # ... and have not come late since (per in-edge)
        self.finished = None  # asyncio future, set when the last step is taken
        self.last_progress = time.monotonic()

    # --- inputs --------------------------------------------------------------------------
    def _on_bundle(self, key, payload):
        """One step's estimates and jam notices from the jammer, all of this player's in-edges."""
        with self.lock:
            got = self.reader.bundle_rows(payload, self.i)  # no stamps: lockstep does not age data
            if got is None:  # not sure: the strict decoder decides, and counts the reason
                rec = self._strict_bundle(key, payload)
                if rec is None:
                    return
                got = rec.k, [e.src for e in rec.est], [e.x.tobytes() for e in rec.est], rec.jam, rec.atk
            self.node.rejected.accepted += 1
            k, srcs, xs, jam, atk = got
            if k == self.k and not self.n_got and len(srcs) + len(jam) == self.m and self.running:
                self.atk = atk is True
                self._take_whole(k, srcs, xs, jam)  # the common case: all of this step at once
                return
            if atk:
                if k == self.k:
                    self.atk = True
                elif self.k < k < self.steps:
                    self.atk_ahead.add(k)
            col = self.col
            for j in jam:
                self._deliver(col[j], k, None, 0)
            for j, xb, st in zip(srcs, xs, repeat(0)):
                self._deliver(col[j], k, xb, st)
            self._maybe_step()

    def _take_whole(self, k, srcs, xs, jam):  # under the lock: the current step's bundle, with every in-edge
        col, last_k, rows, up, ring, rk = self.col, self.last_k, self.rows, self.up, self.ring, k & RING_MASK
        for j, xb in zip(srcs, xs):
            c = col[j]
            rows[c] = xb
            ring[c][rk] = xb
            up[c] = 1
            self.c_received[j] += 1
            if k > last_k[c]:
                last_k[c] = k
        for j in jam:
            c = col[j]
            ring[c][rk] = None
            self.c_notices[j] += 1
            if k > last_k[c]:
                last_k[c] = k
        self.got[:] = self.all_up
        self.n_got = self.m
        self._finish_step()

    def _maybe_step(self):  # under the lock, after deliveries
        if self.n_got == self.m and self.running:
            self._finish_step()

    def _deliver(self, c, k, x, stamp):  # under the lock; x: the estimate's bytes, None for a jam notice
        if k >= self.steps or (k - self.k > self.N and self.carrier):
            # beyond the run, or (carrier detection: a neighbour waits for inputs that reach it from
            # us through at most N - 1 hops) more than N steps ahead: forged or broken, dropped and
            # counted, never buffered. With timeout detection a neighbour may legitimately run far
            # ahead, and what it sends is bounded by the run's own steps.
            self.node.rejected.add(f"{'beyond_run' if k >= self.steps else 'too_far_ahead'}:{self.via[c]}")
            return
        if self.got[c] if k == self.k else self._had(c, k):
            # a second message for one in-edge and step (with no jammer, a replayed estimate
            # reaches the player itself): dropped and counted, not taken as received. The same
            # bytes: a harmless copy; other bytes: two senders on one key, and which one was
            # genuine cannot be told (docs/security-failures.md): the launcher fails the run
            same = self._same_as_taken(c, k, x)
            self.node.rejected.add("duplicate" if same is True else
                                   f"{'conflict' if same is False else 'stale_duplicate'}:{self.via[c]}")
            return
        self._count_input(c, k, x)
        if k == self.k:
            self._place(c, x)
        elif k > self.k:
            self.ahead.setdefault(k, []).append((c, x))
        else:
            self.c_late[self.senders[c]] += 1  # missed its deadline: counted, not used
            if self.k - k <= RING:
                self.ring[c][k & RING_MASK] = x  # what came for it, to compare any copy with

    def _had(self, c, k):  # k != self.k: has in-edge c's step k come already?
        if k > self.k:
            return any(cc == c for cc, _ in self.ahead.get(k, ()))
        if self.carrier:  # an earlier step was taken only once all of its inputs had come
            return True
        pending = self.lost_pending[c]  # timeout: late is a step taken as lost, the first time it comes
        if k in pending:
            pending.discard(k)
            return False
        return True

    def _same_as_taken(self, c, k, x):
        """Is x what in-edge c delivered for step k? True, False, or None (no longer known)."""
        if k == self.k:
            return (self.rows[c] == x) if self.up[c] else x is None
        if k > self.k:
            return any(cc == c and xx == x for cc, xx in self.ahead.get(k, ()))
        if self.k - k > RING:
            return None
        had = self.ring[c][k & RING_MASK]
        return None if had is _UNKNOWN else had == x

    def _place(self, c, x):  # a step's input, once per in-edge: _deliver has dropped and counted copies
        self.ring[c][self.k & RING_MASK] = x
        self.got[c] = 1
        self.n_got += 1
        if x is not None:
            self.rows[c] = x
            self.up[c] = 1

    # --- steps ---------------------------------------------------------------------------
    def _finish_step(self):  # under the lock; loops while inputs for the next step are in
        while True:
            k, m = self.k, self.m
            up, rows, atk = bytes(self.up), self.rows, self.atk
            self.got, self.up, self.rows, self.n_got = bytearray(m), bytearray(m), [self.zero_row] * m, 0
            self.atk = False
            try:
                self.advance(k, up, rows, atk)
            except UserCodeError as exc:  # a user gradient failed: one line, the step, and stop
                self.running = False
                self._signal_done(self._user_code_failed(exc, k))
                return
            self.k = k + 1
            if self.atk_ahead and self.k in self.atk_ahead:
                self.atk_ahead.discard(self.k)
                self.atk = True
            if self.k >= self.steps:
                self.running = False
                self._signal_done()
                return
            self.publish(self.k)
            self._arm_deadline(self.k)
            for c, x in self.ahead.pop(self.k, ()):
                self._place(c, x)
            if self.n_got < m:
                return

    def _signal_done(self, failure: str | None = None):
        self.failure = failure
        fut = self.finished
        self.node.loop.call_soon_threadsafe(lambda: fut.done() or fut.set_result(None))

    def _arm_deadline(self, k):
        if self.detection == "timeout":
            loop = self.node.loop
            loop.call_soon_threadsafe(loop.call_later, self.deadline_s, self._expire, k)
        else:
            self.last_progress = time.monotonic()

    def _expire(self, k):  # on the loop, at step k's deadline
        with self.lock:
            if not self.running or self.k != k:
                return
            for c in range(self.m):
                if self.got[c]:
                    continue
                self.ring[c][k & RING_MASK] = _UNKNOWN
                j = self.senders[c]
                self.c_lost[j] += 1
                self.lost_pending[c].add(k)
                if len(self.lost_steps[j]) < MAX_LOST_LISTED:
                    self.lost_steps[j].append(k)
            self.got[:] = self.all_up
            self.n_got = self.m
            self._finish_step()

    async def run(self, start=None):
        """Step 0 at once (``start``, the launcher's start, is not needed), then every step as its
        inputs complete, on the threads that deliver them; returns after the last one. Carrier
        detection never hangs: no progress for ``STALL_TIMEOUT_S`` (5 s once something was refused
        that names a key) fails the player, naming whom it waits for."""
        self.finished = self.node.loop.create_future()
        with self.lock:
            self.running = True
            self.started_ns = time.time_ns()  # step 0: the launcher measures start-up to here
            for c, x in self.ahead.pop(0, ()):
                self._place(c, x)
            self.publish(0)
            self._arm_deadline(0)
            self.last_progress = time.monotonic()
            if self.n_got == self.m:
                self._finish_step()
        while True:
            try:
                await asyncio.wait_for(asyncio.shield(self.finished), 1.0)
                break
            except asyncio.TimeoutError:
                with self.lock:
                    # refused messages that name a key (a second sender on it, a step out of the
                    # window): a stall after them is their doing, and is said at once (5 s)
                    seen = {r: n for r, n in self.node.rejected.counts.items() if "/" in r.partition(":")[2]}
                    wait = min(STALL_TIMEOUT_S, 5.0) if seen else STALL_TIMEOUT_S
                    stalled = self.detection == "carrier" and time.monotonic() - self.last_progress > wait
                    if stalled:
                        missing = [self.senders[c] for c in range(self.m) if not self.got[c]]
                        msg = (f"player {self.i}: stalled at step {self.k}: nothing from {missing} "
                               f"for {wait:g} s")
                        if seen:
                            msg += "; it refused " + ", ".join(f"{n} {r}" for r, n in sorted(seen.items()))
                        raise RuntimeError(msg)

    def _mode_report(self) -> dict:
        return {"late": _text_keys(self.c_late), "lost_steps": _text_keys(self.lost_steps), "ticks_late": 0}
