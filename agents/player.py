"""A player: an asyncio task with its own Zenoh session, in a process of its own or, several
to a process, in a player host (nashnet.runtime.host, ``runtime.players_per_process``).

It knows its own cost (gradient), its in-neighbours and their normal-law weights, kappa
and the step rules -- ``PlayerRule`` from the core -- and nothing of anyone else's cost.
Each step it publishes its estimate on ``out/<i>`` and hears its in-neighbours through the
jammer, one ``bundle`` a step on ``in/<i>`` (or directly on ``out/<j>`` with no jammer).

Modes (``[runtime] mode``):
- lockstep: step k+1 starts when step k's estimate from every in-neighbour is in, or known
  lost -- a carrier ``jam`` notice (detection = carrier) or the deadline (detection = timeout).
  The step is taken on the Zenoh thread that delivered the last input (under a lock): no
  event-loop hop on the hot path. Asyncio keeps the lifecycle and the deadlines.
- realtime: ticks at ``rate_hz`` from the launcher's shared epoch and uses the freshest
  estimate of each neighbour; a neighbour counts as lost while its latest delivery is a jam
  notice (carrier) or older than ``staleness_ms`` (timeout).

Global switching (the paper's (NE2), ``algorithm.switching = "global"``): while any channel of
the network is denied, every player uses the attack law. A player learns that from the jammer's
``atk`` in each bundle, and from its own in-edges (a denied one is such a channel); with no
announcement it has only the latter (docs/protocol.md, "The network's attack state").

The psi handshake of Section IV-A runs on ``flag/<i>/<j>``: a receiver that starts missing
j's data sets psi(i, j) = 1 and tells j; j then holds psi(i, j) = -1 until told 0 again.
Both psi vectors travel in every estimate, so the recorder has them.
"""
from __future__ import annotations

import argparse
import asyncio
import math
import statistics
import threading
import time
from itertools import repeat

import numpy as np

from .. import settings
from ..api import DIVERGE_FACTOR, divergence_bound
from ..core import wire
from ..core.dynamics import PlayerRule
from ..core.errors import ScenarioError
from ..core.games import UserCodeError
from ..core.floatstep import float_step
from ..core.hotpath import EstimateWriter, Reader
from ..core.keys import Keys, player_role
from ..core.scenario import load as load_scenario
from ..runtime.node import Node, add_common_args, open_session, process_main

_isfinite = math.isfinite
MAX_LOST_LISTED = 100_000  # per neighbour, in the report
RING = 1024  # steps of each in-edge's inputs kept, to tell a replayed copy from a conflicting one
RING_MASK = RING - 1
_UNKNOWN = object()  # a ring slot with no input of that step (timeout: taken as lost)
STALL_TIMEOUT_S = settings.get().stall_timeout  # lockstep+carrier never hangs


class Player:
    def __init__(self, node: Node, scenario, i: int, mode: str, detection: str, jammer: bool,
                 deadline_s: float, rate_hz: float, staleness_s: float):
        self.node, self.sc, self.i = node, scenario, i  # i is 1-based
        self.keys = node.keys
        game, graph = scenario.game, scenario.graph
        self.N, self.n, self.h = game.N, game.n, scenario.law.h
        self.steps = scenario.steps
        self.rule = PlayerRule.build(game, graph, scenario.law, i - 1, scenario.X0[i - 1])
        self.senders = [int(j) + 1 for j in self.rule.senders]
        self.receivers = sorted(int(m) + 1 for m in graph.out_neighbours(i - 1))
        self.receivers_set = frozenset(self.receivers)
        self.col = {j: c for c, j in enumerate(self.senders)}
        self.mode, self.detection, self.jammer = mode, detection, jammer
        self.deadline_s, self.rate_hz, self.staleness_s = deadline_s, rate_hz, staleness_s
        self.lock = threading.Lock()
        # lockstep with scalar actions and small n: the step in floats (the same bits, checked by
        # float_step), x a tuple of floats; otherwise numpy, x an array
        self.fast = float_step(self.rule, game, self.n) if mode == "lockstep" else None
        x0 = scenario.X0[i - 1]
        self.x = x0.copy() if self.fast is None else tuple(x0.tolist())
        self.k = 0
        self.running = False  # lockstep: set at start; deliveries before it are kept
        m = len(self.senders)
        self.m = m
        self.nbr = np.zeros((m, self.n))  # realtime: the freshest estimate of each neighbour
        # The current step's inputs, as plain Python (cheaper per delivery than numpy scalars):
        self.got = bytearray(m)  # 1: something (data or notice) arrived for the current step
        self.up = bytearray(m)  # 1: ... and it was data
        self.n_got = 0  # = sum(got), kept by hand: it is asked on every delivery
        self.zero_row = bytes(8 * self.n)
        self.rows = [self.zero_row] * m  # lockstep: the current step's estimates' bytes (zeros: none)
        self.all_up = bytes([1] * m)
        self.up_was = self.all_up  # the in-edge pattern psi_in last told the senders
        self.reader = Reader(self.keys.run, self.n, self.N, senders=self.senders)
        self.writer = EstimateWriter(self.keys.run, i)
        self.lockstep, self.carrier = mode == "lockstep", detection == "carrier"
        law = scenario.law
        self.resilient = law.kind == "resilient"
        self.atk = False  # lockstep: the jammer announced "some channel denied" for the current step
        self.atk_ahead: set[int] = set()  # ... for later steps (their bundles came early)
        self.fresh_atk_k, self.fresh_atk = -1, False  # realtime: the newest announcement
        self.ahead: dict[int, list] = {}  # deliveries for later steps (a neighbour ran ahead)
        # lockstep: what each in-edge delivered for step k (bytes, None for a jam notice), at
        # k & RING_MASK: a second message for a step taken is a harmless copy if it is the same,
        # and a second sender on the key (conflict) if not
        self.ring = [[_UNKNOWN] * RING for _ in range(m)]
        self.via = [keys_rel(self.keys.inbox(i)) if jammer else keys_rel(self.keys.out(j)) for j in self.senders]
        self.fresh_k = np.full(m, -1)  # realtime: step of the freshest delivery per neighbour
        self.fresh_ns = np.zeros(m, np.int64)
        self.fresh_jam = np.zeros(m, bool)
        self.psi_in = np.zeros(self.N, np.int8)
        self.psi_out = np.zeros(self.N, np.int8)
        z = lambda: {j: 0 for j in self.senders}  # noqa: E731
        self.c_received, self.c_notices, self.c_lost, self.c_late = z(), z(), z(), z()
        self.lost_steps = {j: [] for j in self.senders}  # timeout: which steps were taken as lost
        self.lost_pending = [set() for _ in range(m)]  # ... and have not come late since (per in-edge)
        self.last_k = [-1] * m  # newest step heard from each neighbour (data or notice)
        self.c_sent = self.c_flags_sent = self.c_flags_received = self.attack_steps = 0
        self.attack_law_steps = 0  # steps taken under the attack law (SimResult.attacked, per player)
        self.jitter: list[float] = []
        self.ticks_late = 0  # realtime: ticks that began more than a period late
        self.diverged = False
        self.x_bound2 = _own_bound2(scenario)  # |x^i|^2 past it: the run's error is past its bound
        self.ages: list[float] = []
        self.status_every = max(1, self.steps // 50)
        # every published estimate, for the report: the launcher's error curve comes from here,
        # not from a second subscriber on out/* (which doubled every put's destinations)
        self.traj: list[np.ndarray] = []
        self.psi_bytes = None  # (psi_in, psi_out) as sent: rebuilt after either changes
        self.finished = None  # asyncio future, set when the last step is taken
        self.failure: str | None = None
        self.started_ns = None

    # --- wiring ------------------------------------------------------------------------
    def declare(self):
        node, keys = self.node, self.keys
        if self.jammer and self.senders:
            node.subscribe_direct(keys.inbox(self.i), self._on_bundle)
        elif not self.jammer:
            for j in self.senders:
                node.subscribe_direct(keys.out(j), self._make_handler(j))
        node.subscribe_direct(keys.flags_to(self.i), self._on_flag)
        self.out_pub = node.publisher(keys.out(self.i))
        self.flag_pubs = {j: node.publisher(keys.flag(self.i, j)) for j in self.senders}

    def _make_handler(self, j):
        """With no jammer: in-neighbour j's estimates straight from ``out/<j>``."""
        c = self.col[j]
        run, n, N, rejected = self.keys.run, self.n, self.N, self.node.rejected
        read = self.reader.estimate_x

        def handler(key, payload):
            with self.lock:
                got = read(payload, j)
                if got is None:  # not sure: the strict decoder decides, and counts the reason
                    rec = wire.safe_decode(payload, rejected, count_accepted=False, run=run, key=key, n=n, players=N)
                    if rec is None:
                        return
                    if type(rec) is not wire.Estimate:  # the key allows only est: never, but counted
                        rejected.add("wrong_kind")
                        return
                    got = rec.k, rec.x.tobytes(), rec.stamp
                rejected.accepted += 1
                self._deliver(c, *got)
                self._maybe_step()
        return handler

    def _on_bundle(self, key, payload):
        """One step's estimates and jam notices from the jammer, all of this player's in-edges."""
        rejected, col, lockstep = self.node.rejected, self.col, self.lockstep
        with self.lock:
            # lockstep reads no stamps (only realtime ages its data by them)
            got = self.reader.bundle_rows(payload, self.i) if lockstep else self.reader.bundle(payload, self.i)
            if got is None:  # not sure: the strict decoder decides, and counts the reason
                rec = wire.safe_decode(payload, rejected, count_accepted=False, run=self.keys.run, key=key,
                                       n=self.n, players=self.N)
                if rec is None:
                    return
                if any(e.src not in col for e in rec.est) or any(j not in col for j in rec.jam):
                    rejected.add(f"sender_mismatch:{keys_rel(key)}")  # not from an in-neighbour: the whole bundle is dropped
                    return
                xs = [e.x.tobytes() for e in rec.est]
                got = ((rec.k, [e.src for e in rec.est], xs, rec.jam, rec.atk) if lockstep else
                       (rec.k, rec.stamp, [(e.src, xb, e.stamp) for e, xb in zip(rec.est, xs)], rec.jam, rec.atk))
            rejected.accepted += 1
            if lockstep:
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
                est, stamp = zip(srcs, xs, repeat(0)), 0
            else:
                k, stamp, est, jam, atk = got
                if atk is not None and k >= self.fresh_atk_k:
                    self.fresh_atk_k, self.fresh_atk = k, atk
            for j in jam:
                self._deliver(col[j], k, None, stamp)
            for j, xb, st in est:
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
        if self.n_got == self.m and self.running and self.lockstep:
            self._finish_step()

    def _deliver(self, c, k, x, stamp):  # under the lock; x: the estimate's bytes, None for a jam notice
        if self.lockstep and (k >= self.steps or (k - self.k > self.N and self.carrier)):
            # beyond the run, or (carrier detection: a neighbour waits for inputs that reach it from
            # us through at most N - 1 hops) more than N steps ahead: forged or broken, dropped and
            # counted, never buffered. With timeout detection a neighbour may legitimately run far
            # ahead, and what it sends is bounded by the run's own steps.
            self.node.rejected.add(f"{'beyond_run' if k >= self.steps else 'too_far_ahead'}:{self.via[c]}")
            return
        if self.lockstep and (self.got[c] if k == self.k else self._had(c, k)):
            # a second message for one in-edge and step (with no jammer, a replayed estimate
            # reaches the player itself): dropped and counted, not taken as received. The same
            # bytes: a harmless copy; other bytes: two senders on one key, and which one was
            # genuine cannot be told (docs/security-failures.md): the launcher fails the run
            same = self._same_as_taken(c, k, x)
            self.node.rejected.add("duplicate" if same is True else
                                   f"{'conflict' if same is False else 'stale_duplicate'}:{self.via[c]}")
            return
        j = self.senders[c]
        if k > self.last_k[c]:
            self.last_k[c] = k
        if x is None:
            self.c_notices[j] += 1
        else:
            self.c_received[j] += 1
        if not self.lockstep:
            if k >= self.fresh_k[c]:
                self.fresh_k[c], self.fresh_ns[c], self.fresh_jam[c] = k, stamp, x is None
                if x is not None:
                    self.nbr[c] = np.frombuffer(x)
            return
        if k == self.k:
            self._place(c, x)
        elif k > self.k:
            self.ahead.setdefault(k, []).append((c, x))
        else:
            self.c_late[j] += 1  # missed its deadline: counted, not used
            if self.k - k <= RING:
                self.ring[c][k & RING_MASK] = x  # what came for it, to compare any copy with

    def _had(self, c, k):  # lockstep, k != self.k: has in-edge c's step k come already?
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

    def _on_flag(self, key, payload):
        with self.lock:
            rec = wire.safe_decode(payload, self.node.rejected, run=self.keys.run, key=key, players=self.N)
            if type(rec) is wire.Flag:
                if rec.src not in self.receivers_set:
                    # flag/<src>/<i> where src does not receive from i: no such channel. Refused,
                    # and counted against src's key (the launcher fails the run on it)
                    self.node.rejected.add(f"flag_not_neighbour:{keys_rel(key)}")
                    return
                self.c_flags_received += 1
                self.psi_out[rec.src - 1] = -1 if rec.psi == 1 else 0
                self.psi_bytes = None

    # --- the algorithm -----------------------------------------------------------------
    def publish(self, k):
        fast = self.fast
        if fast is None:
            sq = float(self.x @ self.x)
        else:
            sq = sum([v * v for v in self.x])
        if not sq <= self.x_bound2:  # diverged (nan fails the test too): say so once, at once,
            # and send nothing more
            if not self.diverged:
                self.diverged = True
                how = ("its estimate is no longer finite" if not _isfinite(sq) else
                       f"its estimate's norm {math.sqrt(sq):.3g} puts the run's relative error past "
                       f"{DIVERGE_FACTOR:g} x its start")
                self.node.fail(f"player {self.i}: diverged at step {k}: {how}")
            return
        psi = self.psi_bytes
        if psi is None:  # psi changed since the last estimate (rarely: at an attack's edges)
            psi = self.psi_bytes = self.psi_in.tobytes(), self.psi_out.tobytes()
        xb = self.x.tobytes() if fast is None else fast.pack(*self.x)
        self.out_pub.put(self.writer.encode(k, k * self.h, xb, psi[0], psi[1]))
        self.c_sent += 1
        self.traj.append(xb)

    def handshake(self, k, up):
        pattern = bytes(up)
        if pattern == self.up_was:  # psi_in already says this to every sender
            return
        self.up_was = pattern
        for c, j in enumerate(self.senders):
            want = 0 if up[c] else 1
            if self.psi_in[j - 1] != want:
                self.psi_in[j - 1] = want
                self.psi_bytes = None
                self.flag_pubs[j].put(wire.Flag(run=self.keys.run, src=self.i, dst=j, k=k, psi=want).encode())
                self.c_flags_sent += 1

    def advance(self, k, up, rows, attack=False):
        """up: bytes, 1 per in-edge that delivered data at step k; rows: their estimates, as an
        (m, n) array or (lockstep) as each row's bytes, zeros for none; attack: the jammer
        announced that some channel is denied at step k (the rule uses it under global switching)."""
        if up != self.all_up:
            self.attack_steps += 1
            self.attack_law_steps += self.resilient
        elif attack and self.resilient and self.rule.law.switching == "global":
            self.attack_law_steps += 1
        self.handshake(k, up)
        fast = self.fast
        if fast is not None:
            xk = self.x
            self.x = fast.step(xk, fast.unpack_rows(b"".join(rows)), up, attack)
        else:
            if type(rows) is list:
                rows = np.frombuffer(b"".join(rows)).reshape(self.m, self.n)
            xk, self.x = self.x, self.rule.step(self.x, rows, up, attack)
        if k % self.status_every == 0:  # x(k): the launcher's progress line shows its error
            self.node.status(k, k * self.h, {"attack_steps": self.attack_steps, "x": list(xk) if fast else xk.tolist()})

    def final(self) -> list:
        return list(self.x) if self.fast is not None else self.x.tolist()

    # lockstep ------------------------------------------------------------------------
    def _finish_step(self):  # under the lock; loops while inputs for the next step are in
        while True:
            k, m = self.k, self.m
            up, rows, atk = bytes(self.up), self.rows, self.atk
            self.got, self.up, self.rows, self.n_got = bytearray(m), bytearray(m), [self.zero_row] * m, 0
            self.atk = False
            try:
                self.advance(k, up, rows, atk)
            except UserCodeError as exc:  # a user gradient failed: one line, the step, and stop
                self._user_code_failed(exc, k)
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

    def _user_code_failed(self, exc, k):  # under the lock
        msg = str(exc.at(f"player {self.i}'s step {k}", self.sc.path))
        self.running = False
        self.node.fail(msg)
        if self.finished is not None:
            self._signal_done(msg)
        else:  # realtime: its loop stops at once
            self.failure = msg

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
            self.got[:] = bytes([1] * self.m)
            self.n_got = self.m
            self._finish_step()

    async def run_lockstep(self):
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

    # realtime ------------------------------------------------------------------------
    async def run_realtime(self, epoch_ns: int):
        period_ns = int(1e9 / self.rate_hz)
        stale_ns = int(self.staleness_s * 1e9)
        for k in range(self.steps):
            target = epoch_ns + k * period_ns
            delay = (target - time.time_ns()) / 1e9
            if delay > 0:
                await asyncio.sleep(delay)
            elif -delay * 1e9 > period_ns:
                self.ticks_late += 1  # started after the next tick was due: the rate was not kept
            with self.lock:
                now = time.time_ns()
                self.jitter.append((now - target) / 1e6)
                self.k = k
                self.publish(k)
                have = self.fresh_k >= 0
                up = have & ~self.fresh_jam
                if self.detection == "timeout":
                    up &= now - self.fresh_ns <= stale_ns
                for c in np.flatnonzero(~up):
                    self.c_lost[self.senders[c]] += 1
                if up.any():
                    self.ages.extend(((now - self.fresh_ns[up]) / 1e6).tolist())
                try:
                    self.advance(k, up.tobytes(), self.nbr, self.fresh_atk)
                except UserCodeError as exc:
                    self._user_code_failed(exc, k)
                    break
        self.k = self.steps

    async def drain(self, linger_s: float):
        """Before reporting, hear out what is still in flight: late messages are counted,
        not lost silently. Delivery per edge is in order, so the last step's message (or its
        notice) means nothing more is coming; a silently dropped last step ends by linger_s."""
        end = time.monotonic() + linger_s
        heard = -1
        hard = time.monotonic() + max(60.0, linger_s)  # never longer, whatever keeps arriving
        while time.monotonic() < min(end, hard):
            with self.lock:
                if all(k >= self.steps - 1 for k in self.last_k):
                    return
                now_heard = sum(self.c_received.values()) + sum(self.c_notices.values())
            if now_heard != heard:  # a neighbour still sending (it finishes later than we did):
                heard, end = now_heard, time.monotonic() + linger_s  # linger_s from its last message
            await asyncio.sleep(0.01)

    def report_data(self, wall_s: float) -> dict:
        s = lambda d: {str(j): v for j, v in d.items()}  # noqa: E731 - msgpack map keys as text
        data = {"player": self.i, "steps": self.k, "final": self.final(), "sent": self.c_sent,
                "received": s(self.c_received), "jam_notices": s(self.c_notices),
                "lost": s(self.c_lost), "late": s(self.c_late), "receivers": self.receivers,
                "lost_steps": s(self.lost_steps),
                "trajectory": b"".join(self.traj),  # x(0..), n float64 a step
                "flags_sent": self.c_flags_sent, "flags_received": self.c_flags_received,
                "attack_steps": self.attack_steps, "attack_law_steps": self.attack_law_steps,
                "rejected": self.node.rejected.as_dict(),
                "wall_s": wall_s, "steps_per_s": self.k / wall_s if wall_s > 0 else None,
                "mode": self.mode, "detection": self.detection, "ticks_late": self.ticks_late, "started_ns": self.started_ns}
        for name, vals in (("tick_jitter_ms", self.jitter), ("data_age_ms", self.ages)):
            if vals:
                v = sorted(vals)
                data[name] = {"mean": statistics.fmean(v), "p50": v[len(v) // 2],
                              "p99": v[int(0.99 * (len(v) - 1))], "max": v[-1]}
        return data


# ----------------------------------------------------------------------- process entry

def _own_bound2(sc) -> float:
    """|x^i|^2 above which the run has diverged by api.diverged_at's rule whatever the others'
    estimates: |x^i - x*| > B sqrt(N) |x*| puts the stacked relative error above B, B the bound
    of its start, and |x^i| > |x*| + B sqrt(N) |x*| implies it. (The launcher applies the exact
    rule to the error curve; this one only stops a player that is surely past it.)"""
    xs = np.asarray(sc.x_star, float)
    ns = float(np.linalg.norm(xs))
    denom = max(math.sqrt(sc.N) * ns, 1e-300)
    e0 = float(np.linalg.norm(np.asarray(sc.X0, float) - xs)) / denom
    b = (ns + divergence_bound(e0) * denom) ** 2
    return b if math.isfinite(b) else math.inf


def keys_rel(key: str) -> str:
    """``nashnet/<run>/out/2`` -> ``out/2``: the key a rejection reason names."""
    return key.split("/", 2)[2] if key.count("/") >= 2 else key


def add_player_args(p: argparse.ArgumentParser) -> None:
    add_common_args(p, "player")
    p.add_argument("--id", type=int, default=settings.get().player_id,
                   help="this player's number, 1..N [env NASHNET_ID]")
    p.add_argument("--peers", default=settings.get().peers,
                   help="comma-separated roles to wait for before step 0 (default: jammer and neighbours)")
    p.add_argument("--no-jammer", action="store_true", help="talk to neighbours directly (overrides runtime.jammer)")


async def _amain(args, load=load_scenario) -> int:
    sc = load(args.scenario)  # a player host passes one load shared by its players
    if not 1 <= args.id <= sc.N:
        raise ScenarioError("--id", f"expected a player number in 1..{sc.N}, got {args.id}")
    rt = sc.runtime
    jammer = rt.jammer and not args.no_jammer
    keys = Keys(args.run, sc.N)
    session = open_session(args, sc.runtime.mode)
    role = player_role(args.id)
    try:
        node = Node(session, keys, role, exit_with_coordinator=args.exit_with_coordinator)
        player = Player(node, sc, args.id, rt.mode, rt.detection, jammer, rt.deadline_ms / 1e3,
                        rt.rate_hz, rt.staleness_ms / 1e3)
        player.declare()
        node.announce()
        if args.peers:
            peers = [p for p in args.peers.split(",") if p]
        else:
            nb = sorted(set(player.senders) | set(player.receivers))
            peers = (["jammer"] if jammer else []) + [player_role(j) for j in nb]
        start = await node.wait_start(peers, args.start_timeout, scenario=sc)
        t0 = time.perf_counter()
        if rt.mode == "lockstep":
            await player.run_lockstep()
        else:
            await player.run_realtime(start.epoch_ns)
        if player.failure:
            await asyncio.sleep(0.2)  # its report (the error) leaves before the session closes
            raise RuntimeError(player.failure)
        wall = time.perf_counter() - t0
        await player.drain(max(0.5, 3 * rt.deadline_ms / 1e3) if rt.detection == "timeout" else 2.0)
        with player.lock:
            data = player.report_data(wall)
        await node.finish(data, args.json)  # the report and the last flags leave before closing
        return 0
    finally:
        session.close()


def player_main(args) -> int:
    return process_main("player", _amain, args)
