"""What a player does in either mode (``agents/lockstep.py``, ``agents/realtime.py``).

A player knows its own cost (gradient), its in-neighbours and their normal-law weights, kappa
and the step rules -- ``PlayerRule`` from the core -- and nothing of anyone else's cost.
Each step it publishes its estimate on ``out/<i>`` and hears its in-neighbours through the
jammer, ``bundle`` messages on ``in/<i>`` (or directly on ``out/<j>`` with no jammer).

Shared by both modes, here: the wiring (subscriptions and publishers), the direct handler for
``out/<j>`` with no jammer, the strict decode of a bundle the fast reader was not sure of, the
psi handshake of Section IV-A, publishing an estimate, taking a step (``advance``), hearing out
late messages and the report. The modes differ in when a step is taken and what a step's
inputs are; each subclass holds only the state its own way needs.

The psi handshake runs on ``flag/<i>/<j>``: a receiver that starts missing j's data sets
psi(i, j) = 1 and tells j; j then holds psi(i, j) = -1 until told 0 again. Both psi vectors
travel in every estimate, so the recorder has them.

Global switching (the paper's (NE2), ``algorithm.switching = "global"``): while any channel of
the network is denied, every player uses the attack law. A player learns that from the jammer's
``atk`` in each bundle, and from its own in-edges (a denied one is such a channel); with no
announcement it has only the latter (docs/protocol.md, "The network's attack state").

A second message for one (in-edge, step) is refused in both modes, by the reasons the launcher
fails a run on when they name a key (``nashnet.runtime.checks.SEEN``): the same bytes are a
harmless ``duplicate``; other bytes ``conflict:<key>``; a step too old to compare
``stale_duplicate:<key>``; a step past the run ``beyond_run:<key>``.
"""
from __future__ import annotations

import asyncio
import math
import statistics
import threading
import time

import numpy as np

from ..api import DIVERGE_FACTOR, divergence_bound
from ..core import wire
from ..core.dynamics import PlayerRule
from ..core.hotpath import EstimateWriter, Reader
from ..runtime.node import Node

_isfinite = math.isfinite
MAX_LOST_LISTED = 100_000  # per neighbour, in the report
RING = 1024  # steps of each in-edge's inputs kept, to tell a replayed copy from a conflicting one
RING_MASK = RING - 1


class Player:
    """One player, either mode; the mode's subclass decides when a step is taken.

    Subclasses provide ``_on_bundle(key, payload)`` (a jammer's bundle on ``in/<i>``),
    ``_deliver(c, k, x, stamp)`` (one input: in-edge c's step k, its estimate's bytes or None
    for a jam notice), ``_maybe_step()`` (after deliveries) and ``run(start)``; every one of
    them is called under ``self.lock``, except ``run``."""

    MODE = ""  # "lockstep" | "realtime": the report's "mode"

    def __init__(self, node: Node, scenario, i: int, detection: str, jammer: bool):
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
        self.m = len(self.senders)
        self.detection, self.jammer = detection, jammer
        self.carrier = detection == "carrier"
        self.lock = threading.Lock()
        # the step in floats (lockstep with scalar actions and small n sets it: the same bits,
        # checked by float_step, x a tuple of floats); None: numpy, x an array
        self.fast = None
        self.x = scenario.X0[i - 1].copy()
        self.k = 0
        self.all_up = bytes([1] * self.m)
        self.up_was = self.all_up  # the in-edge pattern psi_in last told the senders
        self.reader = Reader(self.keys.run, self.n, self.N, senders=self.senders)
        self.writer = EstimateWriter(self.keys.run, i)
        self.resilient = scenario.law.kind == "resilient"
        # the key a refusal names, per in-edge: the jammer's in/<i>, or j's out/<j> with no jammer
        self.via = [keys_rel(self.keys.inbox(i)) if jammer else keys_rel(self.keys.out(j)) for j in self.senders]
        self.psi_in = np.zeros(self.N, np.int8)
        self.psi_out = np.zeros(self.N, np.int8)
        z = lambda: {j: 0 for j in self.senders}  # noqa: E731
        self.c_received, self.c_notices, self.c_lost = z(), z(), z()
        self.last_k = [-1] * self.m  # newest step heard from each neighbour (data or notice)
        self.c_sent = self.c_flags_sent = self.c_flags_received = self.attack_steps = 0
        self.attack_law_steps = 0  # steps taken under the attack law (SimResult.attacked, per player)
        self.diverged = False
        self.x_bound2 = _own_bound2(scenario)  # |x^i|^2 past it: the run's error is past its bound
        self.status_every = max(1, self.steps // 50)
        # every published estimate, for the report: the launcher's error curve comes from here,
        # not from a second subscriber on out/* (which doubled every put's destinations)
        self.traj: list[bytes] = []
        self.psi_bytes = None  # (psi_in, psi_out) as sent: rebuilt after either changes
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
        read, lock = self.reader.estimate_x, self.lock
        deliver, maybe_step = self._deliver, self._maybe_step

        def handler(key, payload):
            with lock:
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
                deliver(c, *got)
                maybe_step()
        return handler

    def _strict_bundle(self, key, payload):
        """A bundle the fast reader was not sure of, through the strict decoder (which counts
        what it refuses); None if refused. A bundle naming a sender that is not an in-neighbour
        is dropped whole and counted against the key."""
        rejected = self.node.rejected
        rec = wire.safe_decode(payload, rejected, count_accepted=False, run=self.keys.run, key=key,
                               n=self.n, players=self.N)
        if rec is None:
            return None
        col = self.col
        if any(e.src not in col for e in rec.est) or any(j not in col for j in rec.jam):
            rejected.add(f"sender_mismatch:{keys_rel(key)}")
            return None
        return rec

    def _count_input(self, c, k, x) -> None:  # under the lock: an input taken (not refused), one at a time
        """In-edge c's step k counted as received (x its bytes) or as a jam notice (x None)."""
        if k > self.last_k[c]:
            self.last_k[c] = k
        if x is None:
            self.c_notices[self.senders[c]] += 1
        else:
            self.c_received[self.senders[c]] += 1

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
        psi_in, psi_out = psi
        xb = self.x.tobytes() if fast is None else fast.pack(*self.x)
        self.out_pub.put(self.writer.encode(k, k * self.h, xb, psi_in, psi_out))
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
        (m, n) array (realtime) or as each row's bytes, zeros for none (lockstep); attack: the
        jammer announced that some channel is denied at step k (the rule uses it under global
        switching)."""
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

    def _user_code_failed(self, exc, k) -> str:  # under the lock: a user gradient failed
        """Say it in one line, with the step, and fail the run; returns the line (the mode stops)."""
        msg = str(exc.at(f"player {self.i}'s step {k}", self.sc.path))
        self.node.fail(msg)
        return msg

    # --- the end -----------------------------------------------------------------------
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
        s = _text_keys
        data = {"player": self.i, "steps": self.k, "final": self.final(), "sent": self.c_sent,
                "received": s(self.c_received), "jam_notices": s(self.c_notices),
                "lost": s(self.c_lost), "receivers": self.receivers,
                "trajectory": b"".join(self.traj),  # x(0..), n float64 a step
                "flags_sent": self.c_flags_sent, "flags_received": self.c_flags_received,
                "attack_steps": self.attack_steps, "attack_law_steps": self.attack_law_steps,
                "rejected": self.node.rejected.as_dict(),
                "wall_s": wall_s, "steps_per_s": self.k / wall_s if wall_s > 0 else None,
                "mode": self.MODE, "detection": self.detection, "started_ns": self.started_ns}
        data.update(self._mode_report())
        return data

    def _mode_report(self) -> dict:
        """The mode's own report fields; every mode gives ``late``, ``lost_steps`` and ``ticks_late``."""
        raise NotImplementedError


def _text_keys(d: dict) -> dict:
    return {str(j): v for j, v in d.items()}  # msgpack map keys as text


def summary(vals: list[float]) -> dict:
    """mean, p50, p99 and max of ``vals`` (non-empty), for the report."""
    v = sorted(vals)
    return {"mean": statistics.fmean(v), "p50": v[len(v) // 2], "p99": v[int(0.99 * (len(v) - 1))], "max": v[-1]}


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
