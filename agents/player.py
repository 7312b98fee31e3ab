"""A player process: an asyncio task with its own Zenoh session, in a process of its own or,
several to a process, in a player host (nashnet.runtime.host, ``runtime.players_per_process``).

The entry points live here (``nashnet player``: ``add_player_args``, ``player_main``, and
``_amain``, which a player host runs once per player); the player itself is one class per mode
(``[runtime] mode``) over what both share:

- ``agents/base.py``, ``Player``: wiring, the psi handshake, publishing, a step, the report;
- ``agents/lockstep.py``, ``LockstepPlayer``: step k+1 once step k's inputs are all in or known
  lost, taken on the Zenoh thread that delivered the last one;
- ``agents/realtime.py``, ``RealtimePlayer``: a tick at ``rate_hz`` from the launcher's epoch,
  stepping with the freshest estimate of each neighbour.
"""
from __future__ import annotations

import argparse
import asyncio
import time

from .. import settings
from ..core.errors import ScenarioError
from ..core.keys import Keys, player_role
from ..core.scenario import load as load_scenario
from ..runtime.node import Node, add_common_args, open_session, process_main
from .base import MAX_LOST_LISTED, RING, RING_MASK, Player, keys_rel
from .lockstep import STALL_TIMEOUT_S, LockstepPlayer
from .realtime import RealtimePlayer

__all__ = ["MAX_LOST_LISTED", "RING", "RING_MASK", "STALL_TIMEOUT_S", "LockstepPlayer", "Player", "RealtimePlayer",
           "add_player_args", "keys_rel", "make_player", "player_main"]


def make_player(node: Node, scenario, i: int, mode: str, detection: str, jammer: bool, deadline_s: float,
                rate_hz: float, staleness_s: float) -> Player:
    """Player i of ``scenario`` in ``mode`` ("lockstep" or "realtime"), on ``node``."""
    if mode == "lockstep":
        return LockstepPlayer(node, scenario, i, detection, jammer, deadline_s)
    if mode == "realtime":
        return RealtimePlayer(node, scenario, i, detection, jammer, rate_hz, staleness_s)
    raise ScenarioError("runtime.mode", f"expected lockstep or realtime, got {mode!r}")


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
        player = make_player(node, sc, args.id, rt.mode, rt.detection, jammer, rt.deadline_ms / 1e3,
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
        await player.run(start)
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
