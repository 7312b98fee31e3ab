"""N = 50 across five "hosts" through authenticated Zenoh routers (tests/hosts_util.py): five
network namespaces on a private bridge, one ``nashnet router`` per namespace holding the run's
router certificate and ACL (the other four dial the first), the jammer, the recorder and the
coordinator on the first, ten players per namespace in one player host process each; every
process is a Zenoh client of its own namespace's router and of nothing else.

The run goes through the jammer under attacks and must equal the simulator to 1e-9, with every
per-edge count adding up (deploy_util.check_attach_run); the players' traffic must have
crossed namespaces; and a forger on the third host, holding player 2's valid certificate and
linked into the run through its router (it hears the run's estimates), puts player 1's and
player 3's estimates, a bundle for player 1, a report, a start and a flag all along: its
router refuses them, so nothing of it reaches anyone and nothing is rejected late.

The test prints the run's step rate beside that of the same scenario run on one host by
``nashnet run`` (its own launcher, peer links on loopback), measured right after it.

Every address belongs to a namespace the test made (10.213.9.0/24 exists only inside them).
Needs root and iproute2's ``ip``; skipped otherwise."""
import collections
import os
import secrets
import time

import pytest

import nashnet
from nashnet.runtime import credentials as cr
from nashnet.runtime.launcher import run

from deploy_util import Procs, check_attach_run, rel
from hosts_util import (NoNamespaces, forger_argv, namespaces, placement, players_rate, scale_scenario,
                        start_routed_run, tcp_peers, why_no_namespaces)

pytestmark = [pytest.mark.net, pytest.mark.slow]  # namespaces, routers, a run's processes

N, HOSTS, STEPS = 50, 5, 60


def test_fifty_players_on_five_hosts_through_authenticated_routers(tmp_path):
    why = why_no_namespaces()
    if why:
        pytest.skip(why)
    sc, scen = scale_scenario(N, STEPS, tmp_path)
    creds = cr.generate(tmp_path, N, router=True)
    run_id = f"hosts-{os.getpid()}-{secrets.token_hex(2)}"
    runs = tmp_path / "runs"
    runs.mkdir()
    procs = Procs(tmp_path)
    seen = collections.defaultdict(set)  # host -> the addresses its processes held TCP links to
    try:
        with namespaces(HOSTS, "10.213.9") as hosts:
            addr = {h.name: h.addr for h in hosts}

            def sample():
                for name, p in procs.procs.items():
                    if p.poll() is None:
                        seen[where.get(name, "h3")] |= tcp_peers(p.pid)
            try:
                # the forger first: it is linked before the start and speaks through the whole run
                h3 = hosts[2]
                procs.start("forger", forger_argv(creds.file_for("player/2"), h3.router, scen, run_id),
                            netns=h3.netns)
                t_run = time.monotonic()
                where = start_routed_run(procs, sc, scen, run_id, hosts, creds, runs)
                run_procs = [n for n in procs.procs if n != "forger" and not n.startswith("router-")]
                codes = procs.wait(run_procs, timeout=80, poll=sample)
                routers_alive = {n: p.poll() is None for n, p in procs.procs.items() if n.startswith("router-")}
                forger_alive = procs.procs["forger"].poll() is None
            finally:
                procs.stop_all()
    except NoNamespaces as exc:
        pytest.skip(str(exc))
    assert codes == {n: 0 for n in run_procs}, procs.logs()
    assert all(routers_alive.values()) and forger_alive, procs.logs()

    out = {n: procs.json(n) for n in ("coordinator", "jammer", "recorder")}
    out.update({f"player/{i}": procs.json(f"player/{i}") for i in range(1, N + 1)})
    d = out["coordinator"]
    assert d["security"] == "mtls+acl"
    check_attach_run(sc, out, run_id=run_id)  # = the simulator (1e-9), per-edge counts, the MCAP
    # the forger was in the run's network (it heard estimates) and spoke all along; its router
    # refused all it forged, so no participant ever had to reject anything
    forged, heard = (int(w) for w in procs.stdout("forger").split()[-3::2])
    assert forged > 100 and heard > 0, procs.stdout("forger")
    assert d["messages"]["rejected"] == 0 and d["messages"]["rejected_by"] == {}, d["messages"]

    # each host's players linked only to their own router, and the routers to the first host's:
    # every estimate crossed namespaces (a host's links lead to the bridge's addresses only)
    first = hosts[0].addr
    assert set(placement(N, hosts)) == {h.name for h in hosts}
    for h in hosts[1:]:
        assert first in seen[h.name], dict(seen)
    assert {a for a in addr.values() if a != first} <= seen["h1"], dict(seen)
    assert set().union(*seen.values()) <= set(addr.values()) | {"127.0.0.1"}, dict(seen)

    # the same scenario on one host, by the launcher, with the same players per process
    t_one = time.monotonic()
    sc1, _ = scale_scenario(N, STEPS, tmp_path, per_process=N // HOSTS)
    one = run(sc1, out_dir=tmp_path / "one", record=True, timeout=120, run_id=run_id + "-one")
    assert one.ok, one.problems
    assert rel(one.final_estimates, nashnet.simulate(sc).final_estimates) < 1e-9
    spread = players_rate((out[f"player/{i}"] for i in range(1, N + 1)), STEPS)
    local = players_rate((one.reports[f"player/{i}"] for i in range(1, N + 1)), STEPS)
    print(f"\nN = {N}, {STEPS} steps through the jammer, recorded, {N // HOSTS} players per process, "
          f"first step 0 to last end: 5 hosts (a router each, mTLS + ACL) {spread:.1f} steps/s, "
          f"one host (nashnet run, mTLS + ACL) {local:.1f} steps/s, ratio {spread / local:.2f} "
          f"[5-host run {t_one - t_run:.1f} s launch to exit, one-host run {time.monotonic() - t_one:.1f} s]")
