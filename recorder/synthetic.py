"""A synthetic but protocol-exact run (messages built with :mod:`nashnet.core.wire`), for the
recorder's and replay's tests and benchmarks. Not a simulation: the estimates simply decay
exponentially to a made-up NE, with a little drift while a player's in-edge is jammed.

The traffic per step k mimics the networked runtime with a jammer: every player j publishes
``est`` on ``out/<j>``; for every receiver i the jammer sends one ``bundle`` on ``in/<i>`` with
those bytes of every in-edge [i, j] not denied and the senders of the denied ones (each of
which makes the receiver raise a ``flag``);
the jammer announces ``attack`` on/off on ``jam/<i>/<j>``. ``ctl/start`` comes first and a
``report`` from every player and the jammer last.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from nashnet.core import wire
from nashnet.core.keys import Keys

from .mcap_log import McapLogWriter, run_metadata

__all__ = ["SyntheticRun", "write_synthetic_mcap"]


@dataclass
class SyntheticRun:
    run: str = "synth"
    N: int = 5
    steps: int = 200  # steps 0 .. steps-1
    h: float = 0.01
    edges: Sequence[tuple[int, int]] = ((2, 1), (3, 2), (4, 3), (5, 4), (1, 5), (1, 2))
    attacks: Sequence[tuple[tuple[int, int], int, int]] = (((2, 1), 50, 80), ((1, 5), 120, 140))  # edge, first, end (excl.)
    kind: str = "resilient"
    rate: float = 3.0
    t0_ns: int = 1_700_000_000_000_000_000
    dt_ns: int = 10_000  # wall time between consecutive messages
    ne: np.ndarray = field(default_factory=lambda: np.array([41.0, 29.0, 17.0, 5.0, -7.0])[:5])

    def __post_init__(self) -> None:
        self.ne = np.asarray(self.ne, dtype=np.float64)[: self.N]
        if len(self.ne) < self.N:
            self.ne = np.concatenate([self.ne, np.arange(len(self.ne), self.N, dtype=np.float64)])
        self.keys = Keys(self.run)
        self.edges = [tuple(e) for e in self.edges if max(e) <= self.N]
        self.attacks = [(tuple(e), a, b) for e, a, b in self.attacks if tuple(e) in self.edges]

    def metadata(self) -> dict[str, dict[str, str]]:
        return run_metadata(
            run=self.run, scenario_text=self.scenario_text(), ne=self.ne.tolist(), n_players=self.N,
            edges=self.edges, algorithm={"kind": self.kind, "step": self.h, "kappa": 10},
            schedule=[{"edge": list(e), "start": a * self.h, "duration": (b - a) * self.h} for e, a, b in self.attacks],
            versions={"nashnet": "synthetic"},
        )

    def scenario_text(self) -> str:
        return (f'# synthetic run\n[algorithm]\nkind = "{self.kind}"\nstep = {self.h}\n'
                f"[graph]\nedges = {[list(e) for e in self.edges]}\n")

    def denied(self, e: tuple[int, int], k: int) -> bool:
        return any(e == a_e and a <= k < b for a_e, a, b in self.attacks)

    def estimate(self, j: int, k: int) -> np.ndarray:
        N = self.N
        x0 = self.ne + 10.0 * np.cos(np.arange(N) + 0.7 * j) + 5.0
        decay = np.exp(-self.rate * k * self.h)
        return self.ne + (x0 - self.ne) * decay

    def messages(self) -> Iterator[tuple[str, bytes, int]]:
        """(key, wire bytes, receive ns) in the order a recorder would see them."""
        keys, run, N, h = self.keys, self.run, self.N, self.h
        t = self.t0_ns
        dt = self.dt_ns

        def emit(key: str, data: bytes):
            nonlocal t
            t += dt
            return key, data, t

        yield emit(keys.start(), wire.Start(run, self.t0_ns, {"players": N}, stamp=t).encode())
        attack_on = {(e, a) for e, a, _ in self.attacks}
        attack_off = {(e, b) for e, _, b in self.attacks}
        for k in range(self.steps):
            tk = k * h
            for e in self.edges:
                if (e, k) in attack_on:
                    yield emit(keys.jam(*e), wire.AttackEvent(run, e, True, k, tk, stamp=t).encode())
                if (e, k) in attack_off:
                    yield emit(keys.jam(*e), wire.AttackEvent(run, e, False, k, tk, stamp=t).encode())
            est: dict[int, bytes] = {}
            for j in range(1, N + 1):
                pin = np.zeros(N, np.int8)
                pout = np.zeros(N, np.int8)
                for (i, m) in self.edges:
                    if i == j and self.denied((i, m), k):
                        pin[m - 1] = 1
                    if m == j and k > 0 and self.denied((i, m), k - 1):
                        pout[i - 1] = -1
                est[j] = wire.Estimate(run, j, k, tk, self.estimate(j, k), pin, pout, stamp=t).encode()
                yield emit(keys.out(j), est[j])
            bundles: dict[int, tuple[list, list]] = {}
            for (i, j) in self.edges:
                b = bundles.setdefault(i, ([], []))
                if self.denied((i, j), k):
                    b[1].append(j)
                    yield emit(keys.flag(i, j), wire.Flag(run, i, j, k, 1, stamp=t).encode())
                else:
                    b[0].append(est[j])
            for i, (raws, jams) in bundles.items():
                yield emit(keys.inbox(i), wire.Bundle.assemble(run, i, k, raws, jams, stamp=t))
        for j in range(1, N + 1):
            yield emit(keys.report(f"player/{j}"), wire.Report(run, f"player/{j}", {"steps": self.steps}, stamp=t).encode())
        yield emit(keys.report("jammer"), wire.Report(run, "jammer", {"dropped": sum(b - a for _, a, b in self.attacks)}, stamp=t).encode())

    def final_estimates(self) -> dict[int, np.ndarray]:
        return {j: self.estimate(j, self.steps - 1) for j in range(1, self.N + 1)}


def write_synthetic_mcap(path: str, run: SyntheticRun | None = None, **kw) -> tuple[SyntheticRun, dict[str, int]]:
    """Write ``run`` (or ``SyntheticRun(**kw)``) to an MCAP file; returns it and the counts per key."""
    run = run or SyntheticRun(**kw)
    with McapLogWriter(path, run.metadata(), [("scenario.toml", run.scenario_text().encode(), "application/toml")]) as w:
        for key, data, t in run.messages():
            w.write(key, data, t)
        counts = w.counts
    return run, counts


# -- a publisher process, for the recorder's tests and benchmarks -------------------------------


def _steady(run: str, N: int, count: int | None, duration: float | None, rate: float | None):
    """est messages on out/1..N, round robin, k increasing: (key, bytes-builder)."""
    keys = Keys(run)
    outs = [keys.out(j) for j in range(1, N + 1)]
    pin = np.zeros(N, np.int8)
    x = np.arange(N, dtype=np.float64)
    i = 0
    import time as _t

    end = None if duration is None else _t.monotonic() + duration
    while (count is None or i < count) and (end is None or _t.monotonic() < end):
        j = i % N
        k = i // N
        yield outs[j], (lambda j=j, k=k: wire.Estimate(run, j + 1, k, k * 0.01, x + k, pin, pin).encode())
        i += 1


def publish_main(argv: Sequence[str] | None = None) -> int:
    """``python -m nashnet.recorder.synthetic``: publish a synthetic run (or a steady stream) over
    Zenoh after the recorder's liveliness token appears; prints one JSON object with the counts."""
    import argparse
    import asyncio
    import json
    import time

    from nashnet.runtime import door
    from nashnet.runtime.door import declare_block_publisher, wait_for_roles, wait_matching
    from nashnet.runtime.zconf import add_zenoh_args, config_from_args

    ap = argparse.ArgumentParser(prog="python -m nashnet.recorder.synthetic")
    ap.add_argument("--run", default="synth")
    ap.add_argument("--kind", choices=["synthetic", "steady"], default="synthetic")
    ap.add_argument("--players", type=int, default=5)
    ap.add_argument("--steps", type=int, default=200, help="synthetic: number of steps")
    ap.add_argument("--count", type=int, default=None, help="steady: number of messages")
    ap.add_argument("--duration", type=float, default=None, help="steady: seconds to publish")
    ap.add_argument("--rate", type=float, default=None, help="messages per second (default: as fast as possible)")
    ap.add_argument("--reports", action="store_true", help="steady: end with a report from every player")
    ap.add_argument("--prebuild", action="store_true", help="steady: encode all messages before publishing (needs --count)")
    ap.add_argument("--no-express", action="store_true", help="let Zenoh batch messages")
    ap.add_argument("--wait", type=float, default=20.0, help="seconds to wait for the recorder")
    add_zenoh_args(ap)
    args = ap.parse_args(argv)
    keys = Keys(args.run)

    async def go() -> dict:
        session = door.open_session(config_from_args(args))
        report_sub = None
        try:
            loop = asyncio.get_running_loop()
            recorder_report: asyncio.Future = loop.create_future()

            def on_report(key: str, payload: bytes) -> None:  # Zenoh thread
                rec = wire.safe_decode(payload)
                if rec is not None and rec.KIND == "report":
                    loop.call_soon_threadsafe(lambda: recorder_report.done() or recorder_report.set_result(rec.data))

            report_sub = door.subscribe(session, keys.report("recorder"), on_report)
            ends_run = args.kind == "synthetic" or args.reports
            await wait_for_roles(session, keys, ["recorder"], args.wait)
            pubs: dict = {}

            async def pub(key: str):
                p = pubs.get(key)
                if p is None:
                    p = pubs[key] = declare_block_publisher(session, key, express=not args.no_express)
                    await wait_matching(p, args.wait)
                return p

            if args.kind == "synthetic":
                srun = SyntheticRun(run=args.run, N=args.players, steps=args.steps)
                items = [(k, d) for k, d, _ in srun.messages()]
                for k in {k for k, _ in items}:
                    await pub(k)
                source = ((k, (lambda d=d: d)) for k, d in items)
            else:
                for j in range(1, args.players + 1):
                    await pub(keys.out(j))
                source = _steady(args.run, args.players, args.count, args.duration, args.rate)
                if args.prebuild:  # encode everything first, so that only put() is timed
                    source = [(k, (lambda d=make(): d)) for k, make in source]
            sent: dict[str, int] = {}
            t0 = time.monotonic()
            interval = None if not args.rate else 1.0 / args.rate
            i = 0
            for key, make in source:
                if interval is not None:
                    due = t0 + i * interval
                    now = time.monotonic()
                    if due > now + 0.001:
                        time.sleep(due - now)
                pubs[key].put(make())
                sent[key] = sent.get(key, 0) + 1
                i += 1
            if args.kind == "steady" and args.reports:
                for j in range(1, args.players + 1):
                    role = f"player/{j}"
                    p = await pub(keys.report(role))
                    p.put(wire.Report(args.run, role, {"sent": sent.get(keys.out(j), 0)}).encode())
                    sent[keys.report(role)] = 1
            dt = time.monotonic() - t0
            # Closing the session drops what is still queued for the network: wait for the
            # recorder's report (it comes once it has every report) before closing.
            got_report = None
            if ends_run:
                try:
                    got_report = await asyncio.wait_for(recorder_report, args.wait)
                except TimeoutError:
                    got_report = None
            else:
                await asyncio.sleep(0.5)
            out = {"sent": dict(sorted(sent.items())), "total": sum(sent.values()), "seconds": dt,
                   "rate": sum(sent.values()) / dt if dt > 0 else None}
            if got_report is not None:
                out["recorder_report"] = got_report
            return out
        finally:
            try:
                if report_sub is not None:
                    report_sub.undeclare()
            except Exception:
                pass
            door.close(session)

    print(json.dumps(asyncio.run(go()), default=str), flush=True)
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(publish_main())
