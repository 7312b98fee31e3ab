import copy
import importlib
import subprocess
import sys

import pytest

import nashnet

PAPER_EDGES = [[2, 1], [3, 2], [4, 3], [5, 4], [1, 5], [1, 2]]


def energy_dict(duration=5.0, attack=True, **runtime):
    d = {
        "name": "energy-test",
        "game": {"kind": "energy", "a": [1, 1, 1, 1, 1], "b": [10, 15, 20, 25, 30], "c": 0.1, "d": 10},
        "graph": {"edges": copy.deepcopy(PAPER_EDGES)},
        "algorithm": {"kind": "resilient", "kappa": 10, "step": 0.01, "duration": duration,
                      "init_own": [-2, -4, -6, -8, -10], "init_others": [15, 10, 5, 0]},
        "attack": ({"kind": "random", "seed": 1, "N0": 1, "Tf": 1.0, "T0": 0.3, "Ta": 2.5}
                   if attack else {"kind": "none"}),
    }
    if runtime:
        d["runtime"] = runtime
    return d


def registered(module: str, registry: dict, name: str, forget):
    """For a fixture: import an example module that registers ``name`` in ``registry`` (afresh,
    so that it registers again), yield the entry, then ``forget(name)`` and drop the module, so
    that other tests see the built-in registry. ``yield from registered(...)``."""
    sys.modules.pop(module, None)
    importlib.import_module(module)
    try:
        yield registry[name]
    finally:
        forget(name)
        sys.modules.pop(module, None)


@pytest.fixture
def energy_scenario():
    return lambda **kw: nashnet.scenario_from_dict(energy_dict(**kw))


def rerun_processes() -> set[int]:
    """Pids of running Rerun binaries (the viewer/server that the `rerun` wrapper starts)."""
    import os

    found = set()
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                exe = f.read().split(b"\0")[0]
        except OSError:
            continue
        if exe.endswith(b"/rerun") or b"rerun_cli" in exe:
            found.add(int(pid))
    return found


@pytest.fixture(scope="module")
def rerun_env(tmp_path_factory):
    """Environment for processes that use Rerun: a temporary HOME with analytics disabled, so
    nothing is written outside it; at the end of the module, no Rerun process may be left."""
    import os
    import subprocess
    import sys

    home = tmp_path_factory.mktemp("rerun-home")
    env = dict(os.environ, HOME=str(home), XDG_CONFIG_HOME=str(home / ".config"),
               XDG_DATA_HOME=str(home / ".local/share"), XDG_CACHE_HOME=str(home / ".cache"))
    rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
    r = subprocess.run([rerun, "analytics", "disable"], env=env, capture_output=True, text=True,
                       timeout=60, start_new_session=True)
    assert r.returncode == 0, r.stderr
    before = rerun_processes()
    yield env
    assert rerun_processes() - before == set(), "a Rerun process was left running"


NET_MARKS = {"net", "docker"}


@pytest.fixture(autouse=True)
def _pure_unless_marked(request, monkeypatch):
    """A test not marked ``net`` (or ``docker``) may neither open a Zenoh session nor start a
    process: ``pytest -m "not net and not docker"`` must stay the pure suite. An unmarked one
    that tries is stopped at the call and failed, naming the marker to add."""
    if NET_MARKS & {m.name for m in request.node.iter_markers()}:
        yield
        return
    import zenoh

    hits = []

    def refuse(what):
        hits.append(what)
        raise RuntimeError(f"{request.node.nodeid} {what} but is not marked net: "
                           "add @pytest.mark.net (or a module-level pytestmark)")

    real_popen_init = subprocess.Popen.__init__

    def popen_init(self, args, *a, **kw):
        refuse(f"starts a process ({str(args)[:80]})")
        real_popen_init(self, args, *a, **kw)  # unreachable: refuse raises

    monkeypatch.setattr(subprocess.Popen, "__init__", popen_init)
    monkeypatch.setattr(zenoh, "open", lambda *a, **kw: refuse("opens a Zenoh session"))
    yield
    if hits and not getattr(request.node, "_call_failed", False):  # raised, and caught by the code under test
        pytest.fail(f"{request.node.nodeid} {hits[0]} without the net marker", pytrace=False)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    report = yield
    if report.when == "call":  # a refusal that failed the test is not reported twice
        item._call_failed = report.failed
    return report
