"""The jammer: a man-in-the-middle relay between the players.

Players publish on ``out/<j>``. For every receiving edge [i, j] the jammer decides on its own:
the scenario's attack behaviour (``core.behaviour``, default ``drop``) decides from the edges
the schedule denies at the message's step (``schedule.denied_at``) whether the estimate is
forwarded or dropped, the same decision the simulator's mask is built from. A dropped message
is not relayed; with carrier detection the receiver is told so (the paper's assumed detector).
What receiver i gets for step k travels as one ``bundle`` on ``in/<i>``, sent once the step-k
estimates of all of i's in-neighbours are in: the forwarded estimates byte for byte, and the
jammed senders. One put per receiver and step instead of one per edge (realtime relays at
once, a bundle of one). Attack on/off events go to ``jam/<i>/<j>``, per edge as before. Under the paper's global
switch (resilient law, ``switching = "global"``) every bundle also says whether any channel of
the network is denied at its step (``atk``; docs/protocol.md, "The network's attack state").

With ``--tap`` (a recorded run) it also mirrors that hot traffic to the recorder: every message
it took on ``out/*`` (verbatim, garbage included) and every bundle it put on ``in/*``, with its
wall clock, go out together on ``tap/jammer`` every ``TAP_S`` seconds, so that no player's put
and no bundle has the recorder as a second destination (docs/protocol.md, "Why a tap").

Per edge it counts received (from the sender), forwarded and dropped; a malformed message
is dropped and counted by reason, never forwarded and never fatal; a second estimate of
the same sender and step is dropped and counted as ``duplicate``.

Every sender publishes its steps once each, in order (lockstep and realtime alike), and Zenoh
delivers one publisher's puts in order: the jammer takes from ``out/<j>`` only j's next step.
A byte-for-byte copy of a step already taken is a ``duplicate`` (harmless: it changes nothing);
anything else is evidence of a second sender on j's key and is refused and counted under a
reason that names the key (``conflict:out/<j>``, ``out_of_order:out/<j>``, ``too_far_ahead:``,
``beyond_run:``, ``stale_duplicate:``); the launcher fails the run on any of them
(docs/security-failures.md). This also bounds what the jammer buffers: with carrier detection no
step more than N + 1 ahead of a receiver's last bundle (no genuine sender can be), and never a
step beyond the run."""
from __future__ import annotations

import argparse
import asyncio
import threading
import time

from ..core import wire
from ..core.behaviour import Drop, check_maskable
from ..core.hotpath import BundleWriter, Reader
from ..core.keys import Keys, player_role
from ..core.scenario import load as load_scenario
from ..core.schedule import denied_at
from ..runtime.node import Node, add_common_args, open_session, process_main


class TapBuffer:
    """What the jammer relayed, waiting for the next ``tap`` (all under the jammer's lock: taps
    leave in order, and the last one before the jammer's report)."""

    # A tap every 20 ms is ~20 steps of lockstep at N = 5 in one put (~100 items, ~15 KB);
    # the recorder's MCAP log times are the jammer's clock, so the delay costs the record nothing.
    TAP_S = 0.02
    TAP_BYTES = 48 * 1024  # below Zenoh's 64 KB batch, so that a tap is rarely fragmented

    def __init__(self, pub, run: str, prefix: str):
        self.pub, self.run, self.cut = pub, run, len(prefix) + 1
        self.items: list = []
        self.size = 0
        self.seq = 0
        self.n_items = 0
        self.skipped = 0  # messages on keys a tap cannot carry (never one of ours)
        self.open = False  # not before the start barrier has seen the recorder listening
        self.tap_ns = int(self.TAP_S * 1e9)
        self.last = time.time_ns()  # the wall clock the items carry: one clock read per item
        self.suffix: dict[str, str] = {}  # key -> key relative to the prefix

    def add(self, key: str, data: bytes) -> None:
        suffix = self.suffix.get(key)
        if suffix is None:
            suffix = key[self.cut:]
            if not wire.tap_suffix_ok(suffix):  # a key no tap may carry (only a forger's): counted, not sent
                self.skipped += 1
                return
            if len(self.suffix) < 4096:  # garbage keys must not grow it without bound
                self.suffix[key] = suffix
        t = time.time_ns()
        self.items.append([suffix, t, data])
        self.size += len(data)
        if self.open and (self.size >= self.TAP_BYTES or t - self.last >= self.tap_ns):
            self.flush()

    def flush(self) -> None:
        if self.items:
            self.pub.put(wire.Tap.pack(self.run, self.seq, self.items))
            self.seq += 1
            self.n_items += len(self.items)
            self.items, self.size = [], 0
        self.last = time.time_ns()

    def stats(self) -> dict:
        return {"messages": self.seq, "items": self.n_items, "unsent": len(self.items), "skipped": self.skipped}


RING = 1024  # steps of each sender's taken messages kept, to tell a replay from a conflict
RING_MASK = RING - 1


class Jammer:
    # "pull": a thread of ours drains a Zenoh FIFO; "callback": on Zenoh's RX thread (the A/B
    # is bench_floor.py --ab-patch nashnet.attacker.jammer:Jammer.RECEIVE=callback)
    RECEIVE = "pull"

    def __init__(self, node: Node, scenario, detection: str, tap: bool = False):
        self.node, self.sc, self.keys = node, scenario, node.keys
        self.N, self.n, self.h = scenario.N, scenario.game.n, scenario.law.h
        self.carrier = detection == "carrier"
        self.bundle_steps = scenario.runtime.mode == "lockstep"  # realtime: relay at once
        self.receivers = {j + 1: [int(i) + 1 for i in scenario.graph.out_neighbours(j)] for j in range(self.N)}
        self.edges = [(i, j) for j, rs in self.receivers.items() for i in rs]
        self.n_senders = {i + 1: len(scenario.graph.in_neighbours(i)) for i in range(self.N)}
        self.pending_of: dict[int, dict] = {i: {} for i in self.n_senders}  # i -> {k: its bundle so far}
        self.flushed = {i: -1 for i in self.n_senders}  # newest step whose bundle went to i (lockstep)
        # per edge, in the order of self.edges
        self.received = [0] * len(self.edges)
        self.forwarded = [0] * len(self.edges)
        self.dropped = [0] * len(self.edges)
        self.state = [False] * len(self.edges)  # currently denied, as last seen
        self.attacks = [0] * len(self.edges)
        self.messages = 0
        self.max_k = {j: -1 for j in self.receivers}
        self.next_k = {j: 0 for j in self.receivers}  # the only step of j's taken next
        self.taken = {j: [None] * RING for j in self.receivers}  # j's step k at k & RING_MASK
        self.window = self.N + 1 if self.carrier and self.bundle_steps else None
        self.expected_steps = scenario.steps
        self.done = asyncio.Event()
        self.backlog: list | None = []
        self.lock = threading.Lock()
        self.reader = Reader(node.keys.run, self.n, self.N)
        self.bundles = BundleWriter(node.keys.run)
        self.behaviour = scenario.behaviour
        check_maskable(self.behaviour, "the jammer")  # it forwards or drops, nothing else yet
        # drop decides nothing on an undenied edge: with no interval, no step need ask
        self.attacked = bool(scenario.schedule.intervals) or type(self.behaviour) is not Drop
        # drop's decision is the denied set itself (Drop.dropped): no call on the hot path
        self._decide = None if type(self.behaviour) is Drop else self.behaviour.dropped
        self._denied_k, self._denied = None, frozenset()
        law = scenario.law  # announce the network's attack state where a player switches on it
        self.announce = law.kind == "resilient" and law.switching == "global"
        self._edge_set = frozenset(self.edges)
        self._atk = False  # some channel of the network denied at step _denied_k
        # publishers resolved once: the relay is the hot path
        self.in_pub = {}
        self.jam_pub = {}
        self.tap = TapBuffer(node.publisher(node.keys.tap()), node.keys.run, node.keys.prefix) if tap else None
        self.in_key = {i: node.keys.inbox(i) for i in self.n_senders}

    def declare(self):
        for i, m in self.n_senders.items():
            if m:
                self.in_pub[i] = self.node.publisher(self.keys.inbox(i))
        for (i, j) in self.edges:
            self.jam_pub[(i, j)] = self.node.publisher(self.keys.jam(i, j))
        # per sender j, resolved once: (receiver i, edge, index of the edge, i's inbox publisher,
        # i's pending steps, j's bit among i's senders, the bits of all of i's senders)
        eidx = {e: n for n, e in enumerate(self.edges)}
        bit = {(i, j): 1 << c for i in self.n_senders for c, j in
               enumerate(int(s) + 1 for s in self.sc.graph.in_neighbours(i - 1))}
        full = {i: (1 << m) - 1 for i, m in self.n_senders.items()}
        self.route = {j: [(i, (i, j), eidx[(i, j)], self.in_pub[i], self.pending_of[i], bit[(i, j)], full[i])
                          for i in rs] for j, rs in self.receivers.items()}
        self.src_of_key = {self.keys.out(j): j for j in self.receivers}
        # No event-loop hop on the hot path. The estimates of a step arrive in a burst; a thread
        # of ours drains them from a Zenoh FIFO back to back, 4-8 % faster than handling each on
        # Zenoh's RX thread (RECEIVE = "callback", kept for the A/B in bench_floor.py)
        if self.RECEIVE == "callback":
            self.node.subscribe_direct(self.keys.out_any(), self.on_estimate)
        else:
            self.node.subscribe_pumped(self.keys.out_any(), self.on_estimate)

    def on_estimate(self, key, payload):
        with self.lock:
            if self.tap is not None:
                self.tap.add(key, payload)  # as it arrived, before any check: the record is raw
            j = self.src_of_key.get(key)
            k = None if j is None else self.reader.estimate(payload, j)
            rejected = self.node.rejected
            if k is None:  # not sure: the strict decoder decides, and counts the reason
                rec = wire.safe_decode(payload, rejected, run=self.keys.run, key=key, n=self.n, players=self.N)
                if type(rec) is not wire.Estimate:
                    return
                j, k = rec.src, rec.k
            else:
                rejected.accepted += 1
            if k != self.next_k.get(j):
                if not self._copy_of_taken(j, k, payload):
                    return  # refused and counted, never relayed nor buffered
                if not self.bundle_steps:  # realtime relays at once: a copy would go out again
                    rejected.add("duplicate")
                    return
            elif not self._take(j, k, payload):
                return
            if self.backlog is not None:
                # not every receiver's subscription may have reached us yet: hold, never drop
                self.backlog.append((j, k, payload))
                return
            out = self.relay(j, k, payload)
        # Put outside the lock: a put releases the GIL, and other senders' Zenoh threads would
        # otherwise queue on the lock and hand the GIL back and forth. Two bundles for one
        # receiver may then leave out of order; the player keeps a later step's for later.
        for pub, data in out:
            pub.put(data)

    def _take(self, j: int, k: int, payload: bytes) -> bool:
        """j's next step: within the run and (carrier lockstep) the window, then taken."""
        if k >= self.expected_steps:
            self.node.rejected.add(f"beyond_run:out/{j}")
            return False
        w = self.window
        if w is not None:
            flushed = self.flushed
            for i in self.receivers[j]:
                if k > flushed[i] + w:  # no genuine sender runs this far ahead of a receiver
                    self.node.rejected.add(f"too_far_ahead:out/{j}")
                    return False
        self.next_k[j] = k + 1
        self.taken[j][k & RING_MASK] = payload
        return True

    def _copy_of_taken(self, j, k, payload) -> bool:
        """A step of j other than its next: True for a byte-for-byte copy of a step taken (relay()
        counts it as a duplicate per edge, as before); else refused and counted by what it is."""
        nk = self.next_k.get(j)
        if nk is None:
            return False  # not a player's key: safe_decode has counted it
        if k >= self.expected_steps:
            reason = "beyond_run"
        elif k > nk:
            reason = "out_of_order"  # a step of j before j's next one: j never skips
        elif nk - k <= RING:
            if self.taken[j][k & RING_MASK] == payload:
                return True
            reason = "conflict"  # two different messages for one step on one key: two senders
        else:
            reason = "stale_duplicate"  # too old to compare: cannot tell, so not harmless
        self.node.rejected.add(f"{reason}:out/{j}")
        return False

    def open_gate(self):
        """Called once every player's liveliness token is seen: relay what waited (under the
        lock, so that nothing newer overtakes the backlog)."""
        with self.lock:
            backlog, self.backlog = self.backlog, None
            if self.tap is not None:
                self.tap.open = True
            for j, k, payload in backlog:
                for pub, data in self.relay(j, k, payload):
                    pub.put(data)

    def denied(self, k: int) -> frozenset:
        """The edges whose step-k message is dropped: the behaviour's decision on the schedule's
        denied edges at step k, asked once per step (every sender's step-k message needs it)."""
        if k != self._denied_k:
            d = denied_at(self.sc.schedule, self.h, k)
            self._denied_k, self._denied = k, d if self._decide is None else self._decide(d, k, self.edges)
            self._atk = not self._edge_set.isdisjoint(self._denied)
        return self._denied

    def relay(self, j: int, k: int, payload: bytes) -> list:
        """Count and decide sender j's step-k estimate; returns the (publisher, bytes) puts to make."""
        out = []
        self.messages += 1
        if k > self.max_k[j]:
            self.max_k[j] = k
        denied = self.denied(k) if self.attacked else ()
        atk = (self.attacked and self._atk) if self.announce else None
        lockstep, flushed, state = self.bundle_steps, self.flushed, self.state
        received, forwarded, dropped = self.received, self.forwarded, self.dropped
        for i, e, n, pub, pending, bit, full in self.route[j]:
            p = pending.get(k) if lockstep else None
            if lockstep and (k <= flushed[i] or (p is not None and p[2] & bit)):
                self.node.rejected.add("duplicate")  # a second step-k estimate of j: not relayed
                continue
            received[n] += 1
            on = e in denied
            if on is not state[n]:
                state[n] = on
                self.attacks[n] += on
                out.append((self.jam_pub[e], wire.AttackEvent(
                    run=self.keys.run, edge=e, on=on, k=k, t=k * self.h).encode()))
            if p is None:
                p = [[], [], 0]  # forwarded estimates' bytes, jammed senders, bits of the senders seen
                if lockstep:
                    pending[k] = p
            p[2] |= bit
            if on:
                dropped[n] += 1
                if self.carrier:
                    p[1].append(j)
            else:
                forwarded[n] += 1
                p[0].append(payload)
            if not lockstep or p[2] == full:
                if lockstep:
                    del pending[k]
                    flushed[i] = k
                if p[0] or p[1]:  # timeout detection, all jammed: nothing to tell i
                    b = self.bundles.encode(i, k, p[0], p[1], atk=atk)
                    out.append((pub, b))
                    if self.tap is not None:
                        self.tap.add(self.in_key[i], b)
        if k >= self.expected_steps - 1 and all(m >= self.expected_steps - 1 for m in self.max_k.values()):
            self.node.loop.call_soon_threadsafe(self.done.set)
        return out

    def report_data(self, wall_s):
        ed = lambda d: {f"{i},{j}": v for (i, j), v in zip(self.edges, d)}  # noqa: E731
        return {"messages": self.messages, "received": ed(self.received), "forwarded": ed(self.forwarded),
                "dropped": ed(self.dropped), "attacks": ed(self.attacks),
                "dropped_total": sum(self.dropped), "forwarded_total": sum(self.forwarded),
                "rejected": self.node.rejected.as_dict(), "wall_s": wall_s,
                "detection": "carrier" if self.carrier else "timeout",
                **({"tap": self.tap.stats()} if self.tap is not None else {})}

    def close_tap(self) -> None:
        """The last tap, before the report (call under the lock). What arrives later stays
        unsent, and the recorder's count of that key falls short: the launcher says so."""
        if self.tap is not None:
            self.tap.flush()
            self.tap.open = False


def add_jammer_args(p: argparse.ArgumentParser) -> None:
    add_common_args(p, "jammer")
    p.add_argument("--peers", default="", help="comma-separated roles to wait for (default: every player)")
    p.add_argument("--linger", type=float, default=2.0,
                   help="seconds to keep relaying after the last expected step (late messages)")
    p.add_argument("--tap", action="store_true",
                   help="mirror the relayed traffic to the recorder on tap/jammer (its --feed tap); "
                        "waits for the recorder at the start")


async def _amain(args) -> int:
    sc = load_scenario(args.scenario)
    keys = Keys(args.run, sc.N)
    session = open_session(args, sc.runtime.mode)
    node = None
    try:
        node = Node(session, keys, "jammer", exit_with_coordinator=args.exit_with_coordinator)
        jam = Jammer(node, sc, sc.runtime.detection, tap=args.tap)
        jam.declare()
        node.announce()
        peers = [p for p in args.peers.split(",") if p] if args.peers else \
            [player_role(j) for j in range(1, sc.N + 1)]
        if args.tap and "recorder" not in peers:
            peers.append("recorder")  # a tap put before its subscription reached us would be lost
        await node.wait_start(peers, args.start_timeout, scenario=sc)
        jam.open_gate()
        t0 = time.perf_counter()
        # relay until every player's last step went through (or the players' reports say
        # they are done), then linger briefly for late messages
        reports = set()
        all_reports = asyncio.Event()

        def on_report(key, payload):
            rec = wire.safe_decode(payload, node.rejected, run=keys.run, key=key)
            if isinstance(rec, wire.Report) and rec.role.startswith("player/"):
                reports.add(rec.role)
                if len(reports) == sc.N:
                    all_reports.set()
                    jam.done.set()

        node.subscribe(keys.report_any(), on_report)
        await jam.done.wait()
        wall = time.perf_counter() - t0
        try:  # keep relaying late messages until every player has reported
            await asyncio.wait_for(all_reports.wait(), args.linger)
        except asyncio.TimeoutError:
            pass
        with jam.lock:
            jam.close_tap()
            data = jam.report_data(wall)
        await node.finish(data, args.json)
        return 0
    finally:
        if node is not None:
            node.shutdown()  # the session, and the pump thread after it
        else:
            session.close()


def jammer_main(args) -> int:
    return process_main("jammer", _amain, args)
