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
import os
import secrets
import shutil
import subprocess
import time

import pytest

from hosts_util import tcp_peers
from deploy_util import (PLACEMENT, Procs, check_attach_run, endpoints, load_compose,
                         netns_commands, short_energy, start_order)

SUBNET = "10.213.7"
ADDR = {"a": f"{SUBNET}.1", "b": f"{SUBNET}.2", "c": f"{SUBNET}.3"}


pytestmark = [pytest.mark.net, pytest.mark.slow]  # the whole file starts Zenoh peers / child processes


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], check=False, capture_output=True, text=True, timeout=20)


@pytest.fixture
def hosts():
    """{"a": netns, "b": netns, "c": netns}: A holds a bridge (ADDR["a"]); B and C each hang on
    it by a veth pair (ADDR["b"], ADDR["c"]); ``lo`` is up everywhere."""
    if os.geteuid() != 0:
        pytest.skip("needs root (to create network namespaces)")
    if shutil.which("ip") is None:
        pytest.skip("needs iproute2 `ip`")
    tag = f"nn-{os.getpid()}-{secrets.token_hex(2)}"
    ns = {h: f"{tag}-{h}" for h in ADDR}
    created = []
    try:
        for name in ns.values():
            r = _ip("netns", "add", name)
            if r.returncode != 0:
                pytest.skip(f"ip netns add failed: {r.stderr.strip()}")
            created.append(name)
        a = ns["a"]
        steps = [("-n", a, "link", "add", "br0", "type", "bridge"),
                 ("-n", a, "addr", "add", f"{ADDR['a']}/24", "dev", "br0"),
                 ("-n", a, "link", "set", "br0", "up")]
        for h in ("b", "c"):
            steps += [("link", "add", "name", f"v{h}", "netns", a, "type", "veth", "peer", "name", "eth0",
                       "netns", ns[h]),
                      ("-n", a, "link", "set", f"v{h}", "master", "br0"),
                      ("-n", a, "link", "set", f"v{h}", "up"),
                      ("-n", ns[h], "addr", "add", f"{ADDR[h]}/24", "dev", "eth0"),
                      ("-n", ns[h], "link", "set", "eth0", "up")]
        steps += [("-n", name, "link", "set", "lo", "up") for name in ns.values()]
        for args in steps:
            r = _ip(*args)
            if r.returncode != 0:
                pytest.skip(f"ip {' '.join(args)} failed: {r.stderr.strip()}")
        yield ns
    finally:
        for name in created:
            _ip("netns", "del", name)
        left = [n for n in created if n in _ip("netns", "list").stdout.split()]
        assert not left, f"network namespaces left behind: {left}"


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
