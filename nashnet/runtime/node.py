"""What every nashnet process shares: its Zenoh session, its liveliness token, the start
signal, samples handed from Zenoh's threads to asyncio, and its final report.

Zenoh subscriber callbacks run on Zenoh threads; ``Node.subscribe`` hands each sample to
the asyncio loop with ``call_soon_threadsafe`` so that all state is touched by one thread."""
from __future__ import annotations

import argparse
import asyncio
import json
import signal
import sys
import threading
import time

from .. import settings
from ..core import wire
from ..core.keys import Keys
from . import door, tuning, zconf


COORDINATOR = "launcher"  # the role whose liveliness token says the run is still coordinated
COORDINATOR_LINGER_S = 60.0  # --exit-with-coordinator: the longest a participant stays after its report
COORDINATOR_GRACE_S = 5.0  # ... and how long after the coordinator's token went


def add_common_args(p: argparse.ArgumentParser, role_help: str) -> None:
    """Flags shared by player, jammer and recorder; each has an environment fallback
    (NASHNET_SCENARIO, NASHNET_RUN, ...) for containers."""
    p.add_argument("--scenario", default=settings.get().scenario,
                   help="scenario file (.toml/.json) [env NASHNET_SCENARIO]")
    p.add_argument("--run", default=settings.get().run,
                   help="run id: the key prefix nashnet/<run> [env NASHNET_RUN]")
    p.add_argument("--start-timeout", type=float, default=settings.get().start_timeout,
                   help="seconds to wait for every participant and the start signal")
    p.add_argument("--json", action="store_true", help="print the final report as one JSON object")
    add_exit_with_coordinator(p)
    zconf.add_zenoh_args(p)


def add_exit_with_coordinator(p: argparse.ArgumentParser) -> None:
    p.add_argument("--exit-with-coordinator", action="store_true",
                   help="after this process's report, stay until the coordinator has gone (at most "
                        f"{COORDINATOR_LINGER_S:g} s), so that it exits first: what `docker compose up "
                        "--exit-code-from coordinator` needs to return the run's exit code")


async def linger_for_coordinator(gone: asyncio.Event) -> None:
    """After the report: stay until the coordinator's token has gone (``gone``) and then for
    COORDINATOR_GRACE_S more (its process exits a little after its session closes), so that it
    exits first; a SIGTERM (compose stopping the others once the coordinator exited) ends the
    wait at once, and this process, done, exits 0. At most COORDINATOR_LINGER_S in all."""
    loop = asyncio.get_running_loop()
    term = asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        try:
            loop.add_signal_handler(sig, term.set)
        except (NotImplementedError, RuntimeError, ValueError):  # not the main thread, or no such signal
            pass
    deadline = loop.time() + COORDINATOR_LINGER_S
    waits = [asyncio.ensure_future(gone.wait()), asyncio.ensure_future(term.wait())]
    try:
        await asyncio.wait(waits, timeout=COORDINATOR_LINGER_S, return_when=asyncio.FIRST_COMPLETED)
        if gone.is_set() and not term.is_set():
            await asyncio.wait([waits[1]], timeout=max(0.0, min(COORDINATOR_GRACE_S, deadline - loop.time())))
    finally:
        for w in waits:
            w.cancel()


def open_session(args, mode: str | None = None) -> door.Session:
    """The process's Zenoh session; ``mode``: the run's runtime.mode (tuning.before_session)."""
    try:
        conf = zconf.config_from_args(args)
    except ValueError as exc:  # a bad flag or credentials file: bad input, exit 2
        print(f"nashnet: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    tuning.session_config(conf)
    tuning.before_session(mode)
    return door.open_session(conf)


class Node:
    """One participant: session, keys, liveliness token, start barrier, report."""

    def __init__(self, session: door.Session, keys: Keys, role: str, *, exit_with_coordinator: bool = False):
        self.session, self.keys, self.role = session, keys, role
        self.exit_with_coordinator = exit_with_coordinator  # after the report, stay until it is gone
        self.loop = asyncio.get_running_loop()
        self.rejected = wire.RejectCounter()
        self._subs, self._pubs = [], {}
        self._pumps: list[threading.Thread] = []  # subscribe_pumped's threads, joined by shutdown
        self._token = None
        self._ready = None  # the ready token (wait_start), undeclared with the alive one
        self._start = self.loop.create_future()
        self._starts: list = []  # every start heard: a forged one must not decide for us
        self._main = asyncio.current_task()  # what stops when the coordinator goes away
        self.reported = False
        self.abandoned: str | None = None  # why this participant stopped before its end
        self._coordinator_seen = False
        self._coordinator_gone = asyncio.Event()

    # --- plumbing -----------------------------------------------------------------------
    def subscribe(self, key: str, handler) -> None:
        """handler(key: str, payload: bytes) runs on the asyncio loop."""
        call = self.loop.call_soon_threadsafe

        def on_put(k: str, payload: bytes) -> None:
            try:
                call(handler, k, payload)
            except RuntimeError:  # loop closed during shutdown
                pass

        self._subs.append(door.subscribe(self.session, key, on_put))

    def subscribe_direct(self, key: str, handler) -> None:
        """handler(key: str, payload: bytes) runs on a Zenoh thread: the hot path, with no
        hop through the event loop. The handler must lock what it shares."""
        self._subs.append(door.subscribe(self.session, key, handler))

    def subscribe_pumped(self, key: str, handler, capacity: int = 1 << 16) -> None:
        """handler(key: str, payload: bytes) runs on one thread of ours that drains a Zenoh
        FIFO: Zenoh's RX thread only queues (it never takes the GIL), and a burst -- the jammer
        gets N estimates a step at once -- is handled back to back in one wake-up. A full FIFO
        makes Zenoh wait (nothing is dropped). The handler must lock what it shares."""
        fifo = door.subscribe_fifo(self.session, key, capacity)
        self._subs.append(fifo)
        recv, try_recv, rejected = fifo.recv, fifo.try_recv, self.rejected

        def pump():
            while True:
                try:
                    item = recv()  # blocks without the GIL
                except door.Closed:  # undeclared and drained: the end
                    return
                while item is not None:
                    if item is not False:  # False: a delete, taken
                        try:
                            handler(*item)
                        except Exception:  # noqa: BLE001 - a bug must not stop the pump: drop, count
                            rejected.add("internal_error")
                    try:
                        item = try_recv()
                    except door.Closed:
                        return

        t = threading.Thread(target=pump, name=f"pump {key}", daemon=True)
        t.start()
        self._pumps.append(t)

    def publisher(self, key: str) -> "CountingPublisher":
        """A publisher that blocks rather than drops (Zenoh's default DROP loses data) and
        counts what it sent, so every count in the final report can be checked."""
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = CountingPublisher(door.declare_block_publisher(self.session, key))
        return pub

    def put(self, key: str, payload: bytes) -> None:
        self.publisher(key).put(payload)

    def published(self) -> dict[str, int]:
        """Messages sent per key so far (the report's own key not included)."""
        return {k: p.count for k, p in self._pubs.items() if p.count}

    # --- lifecycle ----------------------------------------------------------------------
    def announce(self) -> None:
        """Declare the liveliness token, after every subscriber is declared; from now on, a
        coordinator whose token goes away before this participant has reported ends it too."""
        self.subscribe(self.keys.start(), self._on_start)
        self._token = door.declare_alive(self.session, self.keys, self.role)
        self._subs.append(door.watch_alive(self.session, self.keys.alive(COORDINATOR), self._on_coordinator,
                                           history=True))

    def _on_coordinator(self, key: str, alive: bool) -> None:  # Zenoh thread
        try:
            self.loop.call_soon_threadsafe(self._coordinator_change, alive)
        except RuntimeError:  # loop closed: we are done anyway
            pass

    def _coordinator_change(self, alive: bool) -> None:
        if alive:
            self._coordinator_seen = True
        else:
            self._coordinator_gone.set()
            self._abandon()

    def _abandon(self) -> None:
        """The coordinator (``nashnet run``, the launcher) went away: it failed, was stopped or
        was killed. Nobody will collect this participant's report, so it stops now instead of
        waiting out its stall or start timeout (in containers: so that `up` returns)."""
        if self.reported or self.abandoned or self._main is None or self._main.done():
            return
        self.abandoned = "the coordinator (launcher) went away before this participant finished"
        self._main.cancel(self.abandoned)

    def _on_start(self, key, payload):
        rec = wire.safe_decode(payload, self.rejected, run=self.keys.run, key=key)
        if isinstance(rec, wire.Start):
            self._starts.append(rec)
            if not self._start.done():
                self._start.set_result(rec)

    async def wait_start(self, peers: list[str], timeout: float, scenario=None) -> "wire.Start":
        """The start barrier, on this side: wait for the liveliness tokens of the peers this
        node exchanges data with (so their subscriptions have reached us), say so with a
        ``ready`` token, then wait for the launcher's start, which comes once every
        participant is ready. Waiting for the peers *after* the start let a neighbour that
        needs nothing from us run a short run to its end and leave before we saw its token,
        and we then waited for it for ever (docs/protocol.md, "Start-up").
        With ``scenario``, the start must name the same scenario digest (a coordinator and
        participants started from different files would otherwise compute nonsense)."""
        from .door import wait_for_roles

        if peers:
            await wait_for_roles(self.session, self.keys, peers, timeout)
        self._ready = door.declare_ready(self.session, self.keys, self.role)
        try:
            start = await asyncio.wait_for(asyncio.shield(self._start), timeout)
        except asyncio.TimeoutError:
            raise TimeoutError(f"{self.role}: no start signal on {self.keys.start()} within {timeout:g} s") from None
        theirs = start.data.get("scenario")
        if scenario is not None and theirs is not None and theirs != scenario.digest():
            # the coordinator repeats its start while nobody steps: a start with another digest
            # is rejected, and only if no start with ours follows is the scenario file to blame
            from .checks import matching_start

            try:
                start = await matching_start(self._starts, scenario.digest(), self.rejected)
            except asyncio.CancelledError:
                if not self.abandoned:
                    raise
                # the coordinator that sent the other digest left while we waited for ours (it
                # heard another participant refuse first): say why we would not step, not only that
                asyncio.current_task().uncancel()
                start = None
        if start is None:
            msg = (f"{self.role}: my scenario ({scenario.path or scenario.name}, digest {scenario.digest()}) "
                   f"is not the coordinator's (digest {theirs}): start every participant with the same "
                   f"scenario file as `nashnet run` (on an --insecure run, someone else may be publishing starts)")
            await self._refuse(msg)
        if scenario is not None:
            await self._check_schedule(scenario, start)
        return start

    async def _check_schedule(self, scenario, start) -> None:
        """The start names the coordinator's built schedule: refuse to step on another one."""
        theirs = start.data.get("schedule")
        if theirs is None:  # a coordinator that does not send it
            return
        mine = scenario.schedule_digest(start.data.get("steps", scenario.steps))
        if mine != theirs:
            import numpy as np

            msg = (f"{self.role}: the attack schedule I built from the same scenario denies other (edge, step) "
                   f"pairs than the coordinator's (schedule digest {mine}, the coordinator's {theirs}): run every "
                   f"process with the same nashnet and numpy versions (here numpy {np.__version__})")
            await self._refuse(msg)

    async def _refuse(self, msg: str) -> None:
        """Refuse to start: say why (status and stderr), give the report time to leave, raise."""
        self.fail(msg)
        await asyncio.sleep(0.2)  # closing the session at once could drop the report
        raise RuntimeError(msg)

    def report(self, data: dict) -> None:
        self.reported = True
        data = {**data, "published": self.published()}
        self.put(self.keys.report(self.role), wire.Report(run=self.keys.run, role=self.role, data=data).encode())

    async def finish(self, data: dict, as_json: bool) -> None:
        """The end of a participant: report, give the report time to leave, print it, close."""
        self.report(data)
        await asyncio.sleep(0.2)  # closing the session at once could drop the report
        print_report(self.role, data, as_json)
        if self.exit_with_coordinator and self._coordinator_seen:
            await linger_for_coordinator(self._coordinator_gone)
        self.close()

    def fail(self, error: str) -> None:
        """Tell the coordinator this participant gives up, and why (it stops waiting for us)."""
        self.report({"error": error})

    def status(self, k: int, t: float, data: dict) -> None:
        self.put(self.keys.status(self.role),
                 wire.Status(run=self.keys.run, role=self.role, k=k, t=t, data=data).encode())

    def shutdown(self) -> None:
        """Close the session, then wait for every pump thread to see it end. A thread still in
        Zenoh when the interpreter finalizes is unwound by force on its way back to the GIL, and
        the process aborts ("FATAL: exception not rethrown", rc -6), its work done or not."""
        self.close()
        door.close(self.session)
        for t in self._pumps:
            t.join(5.0)

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:  # noqa: BLE001 - best effort at shutdown
                pass
        for token in (self._ready, self._token):
            if token is not None:
                try:
                    token.undeclare()
                except Exception:  # noqa: BLE001
                    pass


class CountingPublisher:
    """A Zenoh publisher and the number of messages put through it."""

    __slots__ = ("pub", "count")

    def __init__(self, pub):
        self.pub, self.count = pub, 0

    def put(self, payload: bytes) -> None:
        # Counted before it goes: a put returns to a thread that must take the GIL back before
        # it could count, and meanwhile its receiver may finish and the report be read (seen:
        # "in/1: sent 49, recorded 50" in a 50-step run); a put that raises is not counted.
        self.count += 1
        try:
            self.pub.put(payload)
        except BaseException:
            self.count -= 1
            raise

    def undeclare(self) -> None:
        self.pub.undeclare()


def process_main(command: str, amain, args) -> int:
    """``nashnet player|jammer``: run ``amain(args)``; a failure is one line and exit 1."""
    from ..core.errors import ScenarioError

    if not args.scenario:
        raise ScenarioError("--scenario", "required (or set NASHNET_SCENARIO)")
    from .orphan import watch

    watch(command)  # a child of `nashnet run` stops when its launcher is gone
    try:
        return asyncio.run(amain(args))
    except (RuntimeError, TimeoutError) as exc:
        print(f"nashnet {command}: error: {exc}", file=sys.stderr)
        return 1
    except asyncio.CancelledError as exc:  # Node._abandon: the coordinator went away
        why = exc.args[0] if exc.args else "cancelled"
        print(f"nashnet {command}: error: stopped: {why}", file=sys.stderr)
        return 1


def print_report(role: str, data: dict, as_json: bool) -> None:
    if as_json:  # bulk bytes (the trajectory) stay in the report on the wire, not on stdout
        data = {k: f"<{len(v)} bytes>" if type(v) is bytes else v for k, v in data.items()}
        sys.stdout.write(json.dumps({"role": role, **data}, default=str) + "\n")
    else:
        print(f"{role}: " + ", ".join(f"{k}={v}" for k, v in data.items()
                                      if not isinstance(v, (list, dict, bytes))))  # bytes: the trajectory


def now_ns() -> int:
    return time.time_ns()
