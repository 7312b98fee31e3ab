"""Real Zenoh peers on 127.0.0.1: config, discovery through a seed, BLOCK publishing without loss
across processes, the liveliness start barrier and the asyncio subscriber.

Run as a script (``python tests/test_zenoh_plumbing.py sub PORT RUN COUNT``) it is the
subscriber process of ``test_block_publisher_loses_nothing_across_processes``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import subprocess
import sys
import time

import numpy as np
import pytest
import zenoh

from nashnet.core import wire
from nashnet.core.keys import Keys, new_run_id
from nashnet.runtime.door import (AsyncSubscriber, BarrierTimeout, declare_alive, declare_block_publisher,
                                     wait_for_roles, wait_matching)
from nashnet.runtime import zconf
from nashnet.runtime.zconf import add_zenoh_args, config_from_args, free_ports, loopback_config

FAST = dict(scouting_delay_ms=0)  # zenoh.open returns without waiting for gossip discovery


def open_peer(listen: int | None, connect=()) -> zenoh.Session:
    return zenoh.open(loopback_config(listen, connect, **FAST))


def wait_until(pred, timeout: float = 5.0, poll: float = 0.01) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(poll)
    return pred()


# ------------------------------------------------------------------ config
def test_loopback_config_values():
    c = loopback_config(7447, [7448, 7449], timestamping=True)
    assert json.loads(c.get_json("mode")) == "peer"
    assert json.loads(c.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(c.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7448", "tcp/127.0.0.1:7449"]
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False
    assert json.loads(c.get_json("scouting/gossip/enabled")) is True
    assert json.loads(c.get_json("timestamping/enabled")) is True
    # no listen port: still loopback only (zenoh's own default is tcp/[::]:0, every interface)
    assert json.loads(loopback_config(None, []).get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]


def test_zenoh_args(tmp_path):
    ap = add_zenoh_args(argparse.ArgumentParser())
    cfg_file = tmp_path / "z.json5"
    cfg_file.write_text('{ // a JSON5 comment\n mode: "client", scouting: { delay: 123 } }')
    args = ap.parse_args(["-m", "peer", "-e", "tcp/127.0.0.1:7000", "--connect", "tcp/127.0.0.1:7001",
                          "-l", "tcp/127.0.0.1:7002", "-c", str(cfg_file), "--no-multicast-scouting",
                          "--cfg", "transport/unicast/max_links:2",
                          "--cfg", 'listen/endpoints:["tcp/127.0.0.1:7003"]'])
    c = config_from_args(args)
    assert json.loads(c.get_json("mode")) == "peer"  # flag beats file
    assert json.loads(c.get_json("scouting/delay")) == 123  # from the file
    assert json.loads(c.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7000", "tcp/127.0.0.1:7001"]
    assert json.loads(c.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7003"]  # --cfg applied last
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False
    assert json.loads(c.get_json("transport/unicast/max_links")) == 2
    # no flags: a given base config is used as is
    base = loopback_config(7010, [])
    assert json.loads(config_from_args(ap.parse_args([]), base).get_json("listen/endpoints")) == [
        "tcp/127.0.0.1:7010"]
    assert ap.parse_args(["-m", "router"]).mode == "router"
    for bad in (["--cfg", "no-colon"], ["--cfg", "not/a/key:1"], ["--cfg", "mode:[1,"]):
        with pytest.raises(ValueError, match="--cfg"):
            config_from_args(ap.parse_args(bad))
    with pytest.raises(ValueError, match="--config"):
        config_from_args(ap.parse_args(["-c", str(tmp_path / "missing.json5")]))


def test_free_ports():
    ports = free_ports(5)
    assert len(set(ports)) == 5 and all(1024 <= p < 65536 for p in ports)
    start = zconf._ephemeral_start()
    if start is not None:  # below the range the kernel takes outgoing connections' ports from
        assert all(zconf.LISTEN_PORT_FLOOR <= p < start for p in ports)



def test_free_ports_never_offers_a_port_in_use(monkeypatch):
    import socket
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        # a range of eight with the held port in it: asked for two, it must pick the others
        monkeypatch.setattr(zconf, "LISTEN_PORT_FLOOR", port)
        monkeypatch.setattr(zconf, "_ephemeral_start", lambda: port + 8)
        for _ in range(20):
            got = free_ports(2)
            assert port not in got and len(set(got)) == 2  # (were the others taken: the kernel's choice)


# ------------------------------------------------------------------ discovery
@pytest.mark.net
def test_three_peers_through_a_seed_see_each_other():
    p_seed, p_a, p_b = free_ports(3)
    seed = open_peer(p_seed)
    a = open_peer(p_a, [p_seed])
    b = open_peer(p_b, [p_seed])
    try:
        za, zb, zs = str(a.zid()), str(b.zid()), str(seed.zid())
        # gossip scouting tells a and b about each other and they connect directly
        assert wait_until(lambda: zb in map(str, a.info.peers_zid()) and za in map(str, b.info.peers_zid()))
        assert {za, zb} <= set(map(str, seed.info.peers_zid()))
        got: list[bytes] = []
        b.declare_subscriber("plumb/x", zenoh.handlers.Callback(lambda s: got.append(s.payload.to_bytes()),
                                                                 indirect=False))
        pub = declare_block_publisher(a, "plumb/x")
        assert wait_until(lambda: pub.matching_status.matching)
        pub.put(b"via mesh")
        assert wait_until(lambda: got == [b"via mesh"])
        # peers do not route for each other: data still flows once the seed is gone,
        # so a and b really are connected to each other
        seed.close()
        assert wait_until(lambda: zs not in map(str, a.info.peers_zid()))
        pub.put(b"seed gone")
        assert wait_until(lambda: got == [b"via mesh", b"seed gone"])
    finally:
        for s in (a, b, seed):
            s.close()


# ------------------------------------------------------------------ no loss across processes
COUNT = 10_000


def _subscriber_main(port: int, run: str, count: int) -> None:
    """Subprocess: subscribe to P/out/1, declare player/2 alive, report what arrived."""

    async def main() -> dict:
        session = zenoh.open(loopback_config(None, [port], **FAST))
        keys = Keys(run)
        counter = wire.RejectCounter()
        ks: list[int] = []
        done = asyncio.Event()

        def on_msg(key: str, payload: bytes) -> None:
            rec = wire.safe_decode(payload, counter, run=run, key=key, n=5, players=5)
            if rec is not None:
                ks.append(rec.k)
            if len(ks) + counter.total >= count:
                done.set()

        sub = AsyncSubscriber(session, keys.out(1), on_msg)
        token = declare_alive(session, keys, "player/2")
        try:
            await asyncio.wait_for(done.wait(), 20.0)
        except TimeoutError:
            pass
        token.undeclare()
        sub.close()
        session.close()
        return {"received": len(ks), "in_order": ks == list(range(len(ks))), "rejected": counter.total}

    print(json.dumps(asyncio.run(main())), flush=True)


@pytest.mark.net
def test_block_publisher_loses_nothing_across_processes():
    (port,) = free_ports(1)
    run = new_run_id()
    keys = Keys(run)

    async def main() -> dict:
        session = open_peer(port)
        proc = subprocess.Popen([sys.executable, __file__, "sub", str(port), run, str(COUNT)],
                                stdout=subprocess.PIPE, text=True)
        try:
            await wait_for_roles(session, keys, ["player/2"], 20.0)
            pub = declare_block_publisher(session, keys.out(1))
            await wait_matching(pub, 5.0)
            x, z = np.zeros(5), np.zeros(5, np.int8)
            for k in range(COUNT):
                pub.put(wire.Estimate(run, 1, k, k * 0.01, x, z, z).encode())
            out, _ = await asyncio.get_running_loop().run_in_executor(None, lambda: proc.communicate(timeout=30))
            return json.loads(out)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            session.close()

    report = asyncio.run(main())
    assert report == {"received": COUNT, "in_order": True, "rejected": 0}


# ------------------------------------------------------------------ barrier
@pytest.mark.net
def test_barrier_waits_then_releases():
    p0, p1 = free_ports(2)
    keys = Keys(new_run_id())

    async def main():
        waiter = open_peer(p0)
        other = open_peer(p1, [p0])
        tokens = []
        try:
            tokens.append(declare_alive(other, keys, "player/1"))  # present before the wait starts

            async def late():
                await asyncio.sleep(0.3)
                tokens.append(declare_alive(other, keys, "jammer"))
                tokens.append(declare_alive(waiter, keys, "player/2"))  # own tokens count too

            t0 = time.monotonic()
            task = asyncio.create_task(late())
            got = await wait_for_roles(waiter, keys, ["player/1", "player/2", "jammer"], 10.0)
            waited = time.monotonic() - t0
            await task
            return got, waited
        finally:
            for t in tokens:
                t.undeclare()
            other.close()
            waiter.close()

    got, waited = asyncio.run(main())
    assert got == {"player/1", "player/2", "jammer"}
    assert 0.25 <= waited < 5.0


@pytest.mark.net
def test_barrier_times_out_naming_the_missing_roles():
    p0, p1 = free_ports(2)
    keys = Keys(new_run_id())

    async def main():
        waiter = open_peer(p0)
        other = open_peer(p1, [p0])
        lost = declare_alive(other, keys, "player/3")
        kept = declare_alive(other, keys, "player/1")
        await asyncio.sleep(0.1)
        lost.undeclare()  # a token that went away no longer counts
        try:
            with pytest.raises(TimeoutError) as ei:
                await wait_for_roles(waiter, keys, ["player/1", "player/3", "recorder"], 0.5)
            return ei.value
        finally:
            kept.undeclare()
            other.close()
            waiter.close()

    err = asyncio.run(main())
    assert isinstance(err, BarrierTimeout)
    assert err.missing == ["player/3", "recorder"]
    assert "player/3" in str(err) and "recorder" in str(err) and "player/1" not in str(err)
    assert keys.run in str(err)


@pytest.mark.net
def test_barrier_no_roles_and_bad_role():
    (p0,) = free_ports(1)
    keys = Keys(new_run_id())

    async def main():
        s = open_peer(p0)
        try:
            assert await wait_for_roles(s, keys, [], 0.1) == set()
            with pytest.raises(ValueError):
                await wait_for_roles(s, keys, ["nobody"], 0.1)
        finally:
            s.close()

    asyncio.run(main())


# ------------------------------------------------------------------ AsyncSubscriber
@pytest.mark.net
def test_async_subscriber_queue_and_handler():
    p0, p1 = free_ports(2)
    keys = Keys(new_run_id())

    async def main():
        a = open_peer(p0)
        b = open_peer(p1, [p0])
        try:
            loop_thread = []
            handled = []

            def handler(key, payload, recv_ns):
                loop_thread.append(asyncio.get_running_loop() is not None)
                handled.append((key, payload, recv_ns))

            q_sub = AsyncSubscriber(b, keys.inbox(2))
            h_sub = AsyncSubscriber(b, keys.flags_to(1), handler, with_time=True)
            p_in = declare_block_publisher(a, keys.inbox(2))
            p_flag = declare_block_publisher(a, keys.flag(2, 1))
            await wait_matching(p_in, 5.0)
            await wait_matching(p_flag, 5.0)
            t0 = time.time_ns()
            for i in range(3):
                p_in.put(bytes([i]))
            p_flag.put(b"f")
            got = [await asyncio.wait_for(q_sub.get(), 5.0) for _ in range(3)]
            assert got == [(keys.inbox(2), bytes([i])) for i in range(3)]
            for _ in range(200):
                if handled:
                    break
                await asyncio.sleep(0.01)
            assert [(k, p) for k, p, _ in handled] == [(keys.flag(2, 1), b"f")]
            assert t0 <= handled[0][2] <= time.time_ns() and loop_thread == [True]
            with pytest.raises(RuntimeError):
                await h_sub.get()
            q_sub.close()
            q_sub.close()  # idempotent
            h_sub.close()
        finally:
            a.close()
            b.close()

    asyncio.run(main())


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "sub":
        _subscriber_main(int(sys.argv[2]), sys.argv[3], int(sys.argv[4]))
    else:
        sys.exit(f"usage: {sys.argv[0]} sub PORT RUN COUNT")


def test_a_participants_readable_report_leaves_out_bulk_bytes(capsys):
    """The trajectory travels in the report as bytes; the readable line and the JSON name only
    its size, never the raw bytes."""
    from nashnet.runtime.node import print_report

    data = {"steps": 3, "trajectory": bytes(range(200)), "rejected": {}}
    print_report("player/1", data, as_json=False)
    line = capsys.readouterr().out
    assert line.startswith("player/1: ") and "steps=3" in line and "trajectory" not in line
    print_report("player/1", data, as_json=True)
    assert json.loads(capsys.readouterr().out)["trajectory"] == "<200 bytes>"


@pytest.mark.net
def test_a_pumped_subscriber_drains_in_order_and_its_thread_ends_with_the_session():
    """The jammer's receive path: a thread of ours drains a Zenoh FIFO. Shutdown must see that
    thread out of Zenoh before the interpreter finalizes (a daemon thread still blocked in it is
    unwound by force, and the process aborts with rc -6)."""
    from nashnet.runtime.node import Node

    p0, p1 = free_ports(2)
    keys = Keys(new_run_id())

    async def main():
        a = open_peer(p0)
        b = open_peer(p1, [p0])
        got = []
        node = Node(b, keys, "jammer")
        try:
            node.subscribe_pumped(keys.out_any(), lambda key, payload: got.append((key, payload)))
            pub = declare_block_publisher(a, keys.out(3))
            await wait_matching(pub, 5.0)
            for i in range(50):
                pub.put(bytes([i]))
            assert wait_until(lambda: len(got) == 50, 5.0)
            assert got == [(keys.out(3), bytes([i])) for i in range(50)]
            (pump,) = node._pumps
            assert pump.is_alive()  # blocked in the FIFO's recv, without the GIL
        finally:
            node.shutdown()
            a.close()
        assert not pump.is_alive()

    asyncio.run(main())
