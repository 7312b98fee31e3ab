"""docker-compose.yml (and its authenticated variant, ``nashnet compose energy --credentials``)
across "hosts": three Linux network namespaces on a private bridge,
running the compose services' own command lines (tests/deploy_util.py, ``netns_commands``:
service names become the namespaces' addresses, the scenario a shorter one, /runs a
temporary directory; the router is `nashnet router`, as in the containers). Host A holds the router, the jammer, the recorder and the
coordinator (``nashnet run --attach``); the players are spread over hosts B and C and dial
only host A's router, so whatever they exchange crosses namespaces.

Every address the test uses belongs to a namespace it created (10.213.7.0/24 lives only
inside them: nothing is added to the root namespace, no route leads out). Needs root and
iproute2's ``ip``; skipped otherwise. The namespaces go away at the end, whatever happens."""
import collections
import time

import pytest

from hosts_util import NoNamespaces, namespaces, tcp_peers, why_no_namespaces
from deploy_util import (PLACEMENT, Procs, check_attach_run, endpoints, load_compose,
                         netns_commands, short_energy, start_order)

SUBNET = "10.213.7"
ADDR = {"a": f"{SUBNET}.1", "b": f"{SUBNET}.2", "c": f"{SUBNET}.3"}


pytestmark = [pytest.mark.net, pytest.mark.slow]  # the whole file starts Zenoh peers / child processes


@pytest.fixture
def hosts():
    """{"a": netns, "b": netns, "c": netns} (tests/hosts_util.py ``namespaces``): A holds a bridge
    (ADDR["a"]); B and C each hang on it by a veth pair (ADDR["b"], ADDR["c"]); ``lo`` is up
    everywhere."""
    why = why_no_namespaces()
    if why:
        pytest.skip(why)
    try:
        with namespaces(len(ADDR), SUBNET) as made:
            assert [h.addr for h in made] == list(ADDR.values())
            yield {name: h.netns for name, h in zip(ADDR, made)}
    except NoNamespaces as exc:
        pytest.skip(str(exc))


def _run_on_namespaces(tmp_path, hosts, compose, scen):
    """Every service of ``compose`` on its PLACEMENT host, in start order; returns (the services'
    command lines, host -> the addresses its processes held TCP links to, {role: its JSON})."""
    services = compose["services"]
    address = {svc: ADDR[PLACEMENT[svc]] for svc in services}
    runs = tmp_path / "runs"
    runs.mkdir()
    cmds = netns_commands(compose, address, str(scen), str(runs))
    players = sorted(s for s in services if s.startswith("player"))
    assert {PLACEMENT[s] for s in players} == {"b", "c"}

    nashnet_svcs = [s for s in start_order(compose) if s != "router"]  # the run's; the router stays up
    procs = Procs(tmp_path)
    seen = collections.defaultdict(set)  # host -> addresses it held TCP connections to

    def sample():
        for svc, p in procs.procs.items():
            if p.poll() is None:
                seen[PLACEMENT[svc]] |= tcp_peers(p.pid)

    try:
        for svc in start_order(compose):  # router first, the coordinator last (depends_on)
            argv, env = cmds[svc]
            procs.start(svc, argv, env, netns=hosts[PLACEMENT[svc]])
            if svc == "router":  # its dependents wait for service_healthy (a Zenoh client does not retry)
                deadline = time.monotonic() + 30
                while "listening on" not in procs.stdout("router"):
                    assert procs.procs["router"].poll() is None and time.monotonic() < deadline, procs.logs()
                    time.sleep(0.05)
        codes = procs.wait(nashnet_svcs, timeout=60, poll=sample)
        router_alive = procs.procs["router"].poll() is None
    finally:
        procs.stop_all()
    assert codes == {s: 0 for s in nashnet_svcs}, procs.logs()
    assert router_alive, procs.logs()
    assert all(p.poll() is not None for p in procs.procs.values())  # nothing left behind
    out = {("player/" + s[6:] if s in players else s): procs.json(s) for s in nashnet_svcs}
    return cmds, seen, out


def test_compose_deployment_across_network_namespaces(tmp_path, hosts):
    sc, scen = short_energy(tmp_path, duration=4.0)
    compose = load_compose()
    cmds, seen, out = _run_on_namespaces(tmp_path, hosts, compose, scen)
    router_ep = f"tcp/{ADDR['a']}:7447"
    for svc in (s for s in compose["services"] if s.startswith("player")):
        # a player can only reach the others through another namespace
        listen, connect = endpoints(cmds[svc][0])
        assert connect == [router_ep] and listen == [f"tcp/{ADDR[PLACEMENT[svc]]}:{7450 + int(svc[6:])}"], svc
    check_attach_run(sc, out, run_id="demo")
    assert out["coordinator"]["security"] == "insecure"
    # the players did talk across namespaces: B's to A and to C, C's to A and to B
    assert {ADDR["a"], ADDR["c"]} <= seen["b"], dict(seen)
    assert {ADDR["a"], ADDR["b"]} <= seen["c"], dict(seen)
    assert set().union(*seen.values()) <= set(ADDR.values()) | {"127.0.0.1"}, dict(seen)


def test_authenticated_compose_deployment_across_network_namespaces(tmp_path, hosts, capsys, monkeypatch):
    """``nashnet compose energy --credentials DIR``: the router holds the run's router
    certificate and ACL, every other process is its client over mutual TLS, each with its own
    secret (here its file); so B's and C's players reach anyone only through A's router."""
    import yaml

    from nashnet.cli import main

    sc, scen = short_energy(tmp_path, duration=4.0)
    monkeypatch.chdir(tmp_path)
    capsys.readouterr()
    assert main(["compose", "energy", "--credentials", str(tmp_path / "secrets")]) == 0
    compose = yaml.safe_load(capsys.readouterr().out)
    cmds, seen, out = _run_on_namespaces(tmp_path, hosts, compose, scen)
    router_ep = f"tls/{ADDR['a']}:7447"
    for svc in compose["services"]:
        listen, connect = endpoints(cmds[svc][0])
        assert (listen, connect) == (([router_ep], []) if svc == "router" else ([], [router_ep])), svc
    check_attach_run(sc, out, run_id="demo")
    assert out["coordinator"]["security"] == "mtls+acl"
    # B's and C's processes held links to A's router and to nothing else
    assert seen["b"] == {ADDR["a"]} and seen["c"] == {ADDR["a"]}, dict(seen)
