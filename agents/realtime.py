"""The realtime player (``[runtime] mode = "realtime"``): a clock, not a barrier.

It ticks at ``rate_hz`` from the launcher's shared epoch and at each tick steps with the freshest
estimate of each neighbour; a neighbour counts as lost while its latest delivery is a jam notice
(carrier) or older than ``staleness_ms`` (timeout). The jammer relays each estimate at once, a
bundle of one; with no jammer the estimates come straight from ``out/<j>``.

Every (in-edge, step) is delivered once by a genuine network (the jammer relays each sender's
step once, and a sender publishes it once), so, as in lockstep, a second message for one is
refused and counted, never used: the same bytes (a jam notice again is the same) are a harmless
``duplicate``; other bytes -- a jam notice and data for one step among them, which the jammer
never sends both of -- ``conflict:<key>``; a step whose ring slot a newer one has taken
``stale_duplicate:<key>``; a step past the run ``beyond_run:<key>``. The launcher fails a run on
any of them (``nashnet.runtime.checks``).

State of its own: the freshest estimate and its step, time and kind per neighbour
(``nbr``/``fresh_*``), the newest network attack state, the ring of what each in-edge delivered
(step and bytes), and the report's tick jitter, data ages and late ticks.
"""
from __future__ import annotations

import asyncio
import time

import numpy as np

from ..core.games import UserCodeError
from .base import RING, RING_MASK, Player, summary


class RealtimePlayer(Player):
    MODE = "realtime"

    def __init__(self, node, scenario, i: int, detection: str, jammer: bool, rate_hz: float,
                 staleness_s: float):
        super().__init__(node, scenario, i, detection, jammer)
        self.rate_hz, self.staleness_s = rate_hz, staleness_s
        m = self.m
        self.nbr = np.zeros((m, self.n))  # the freshest estimate of each neighbour
        self.fresh_k = np.full(m, -1)  # step of the freshest delivery per neighbour
        self.fresh_ns = np.zeros(m, np.int64)  # ... its sender's stamp
        self.fresh_jam = np.zeros(m, bool)  # ... and whether it was a jam notice
        self.fresh_atk_k, self.fresh_atk = -1, False  # the newest announcement of the network's state
        # what each in-edge delivered: the step held at k & RING_MASK (-1: none yet) and its bytes
        # (None: a jam notice). The step is kept beside the bytes because realtime has no step
        # barrier to say which steps came: a slot holding k is k again, one holding less, k's first
        self.ring_k = [[-1] * RING for _ in range(m)]
        self.ring_x = [[None] * RING for _ in range(m)]
        self.jitter: list[float] = []  # ms each tick began after its due time
        self.ages: list[float] = []  # ms since each estimate used was sent, at its tick
        self.ticks_late = 0  # ticks that began more than a period late

    # --- inputs --------------------------------------------------------------------------
    def _on_bundle(self, key, payload):
        """What the jammer relayed: one estimate or jam notice (a bundle of one)."""
        with self.lock:
            got = self.reader.bundle(payload, self.i)
            if got is None:  # not sure: the strict decoder decides, and counts the reason
                rec = self._strict_bundle(key, payload)
                if rec is None:
                    return
                got = rec.k, rec.stamp, [(e.src, e.x.tobytes(), e.stamp) for e in rec.est], rec.jam, rec.atk
            self.node.rejected.accepted += 1
            k, stamp, est, jam, atk = got
            col, took = self.col, False
            for j in jam:
                took |= self._deliver(col[j], k, None, stamp)
            for j, xb, st in est:
                took |= self._deliver(col[j], k, xb, st)
            # the network's attack state, from a bundle that delivered something (a refused one
            # says nothing the run may use)
            if took and atk is not None and k >= self.fresh_atk_k:
                self.fresh_atk_k, self.fresh_atk = k, atk

    def _deliver(self, c, k, x, stamp) -> bool:  # under the lock; x: bytes, None for a jam notice
        """Keep in-edge c's step k as the freshest if it is; False if refused (and counted)."""
        if k >= self.steps:
            self.node.rejected.add(f"beyond_run:{self.via[c]}")
            return False
        slot = k & RING_MASK
        ks = self.ring_k[c]
        had = ks[slot]
        if had >= k:
            if had == k:  # a second message for this step
                same = self.ring_x[c][slot] == x
                self.node.rejected.add("duplicate" if same else f"conflict:{self.via[c]}")
            else:  # a newer step holds the slot: whether k came cannot be told
                self.node.rejected.add(f"stale_duplicate:{self.via[c]}")
            return False
        ks[slot] = k
        self.ring_x[c][slot] = x
        self._count_input(c, k, x)
        if k >= self.fresh_k[c]:
            self.fresh_k[c], self.fresh_ns[c], self.fresh_jam[c] = k, stamp, x is None
            if x is not None:
                self.nbr[c] = np.frombuffer(x)
        return True

    def _maybe_step(self):  # steps follow the clock, not the deliveries
        pass

    # --- steps ---------------------------------------------------------------------------
    async def run(self, start):
        """Tick k at ``start.epoch_ns + k / rate_hz``: publish x(k), then step with what is fresh."""
        period_ns = int(1e9 / self.rate_hz)
        stale_ns = int(self.staleness_s * 1e9)
        epoch_ns = start.epoch_ns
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
                    self.failure = self._user_code_failed(exc, k)  # the loop stops at once
                    break
        self.k = self.steps

    def _mode_report(self) -> dict:
        data = {"late": {str(j): 0 for j in self.senders}, "lost_steps": {str(j): [] for j in self.senders},
                "ticks_late": self.ticks_late}
        for name, vals in (("tick_jitter_ms", self.jitter), ("data_age_ms", self.ages)):
            if vals:
                data[name] = summary(vals)
        return data
