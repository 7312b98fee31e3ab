"""The start barrier has two phases: every participant's ``alive`` token, then a ``ready`` token
from each player and the jammer once it has seen the tokens of the peers it exchanges data with.
The start goes out only after the second. Before, a participant waited for its peers *after* the
start; a neighbour that needed nothing from it within the run's steps ran the whole (short) run
and closed first, and the late one then waited for a token that was gone: "stalled at step 0"
in player hosts at N = 50, whose last sessions open seconds after their first."""
import os
import textwrap

import numpy as np
import pytest

import nashnet

N, LATE, DELAY_S = 8, 5, 4.0

# Test-only: in the one process named by LATE_PEERS_OF, the peer phase of the start barrier
# begins DELAY_S later (what a session opened seconds after its host-mates' does).
SHIM = textwrap.dedent('''
    import os

    def _role():
        try:
            with open("/proc/self/cmdline", "rb") as f:
                argv = [a.decode() for a in f.read().split(b"\\0") if a]
        except OSError:
            return None
        if "nashnet.runtime.child" not in argv or "--id" not in argv:
            return None
        return f"player/{argv[argv.index('--id') + 1]}"

    if os.environ.get("LATE_PEERS_OF") and _role() == os.environ["LATE_PEERS_OF"]:
        import asyncio
        import nashnet.runtime.door as door

        _real = door.wait_for_roles

        async def _late(*a, **k):
            await asyncio.sleep(float(os.environ["LATE_PEERS_S"]))
            return await _real(*a, **k)
        door.wait_for_roles = _late
''')


def ring_scenario(steps: int):
    """A directed ring (player i+1 hears player i): the late player's in-neighbour needs its
    estimates only N - 1 steps later, so in a run of fewer steps it finishes without them."""
    edges = [[i % N + 1, i] for i in range(1, N + 1)]
    return nashnet.scenario_from_dict({
        "name": "ring-barrier",
        "game": {"kind": "energy", "a": [1.0] * N, "b": [10.0 + 5 * i for i in range(N)], "c": 0.1, "d": 10},
        "graph": {"edges": edges},
        "algorithm": {"kind": "resilient", "kappa": 10, "step": 0.01, "duration": steps * 0.01},
        "attack": {"kind": "none"},
    })


@pytest.mark.net
def test_a_participant_late_to_see_its_peers_holds_the_start_not_the_run(tmp_path, monkeypatch):
    steps = N - 3  # the late player's in-neighbour (N - 1 hops away) runs all of them without it
    sc = ring_scenario(steps)
    (tmp_path / "shim").mkdir()
    (tmp_path / "shim" / "sitecustomize.py").write_text(SHIM)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(tmp_path / "shim"), os.environ.get("PYTHONPATH", "")]))
    monkeypatch.setenv("LATE_PEERS_OF", f"player/{LATE}")  # the launcher's children inherit it
    monkeypatch.setenv("LATE_PEERS_S", str(DELAY_S))
    monkeypatch.setenv("NASHNET_STALL_TIMEOUT", "10")  # the old order failed here, not at the timeout
    res = nashnet.run(sc, out_dir=tmp_path / "out", record=False, timeout=60)
    assert res.ok, res.problems
    # the late player really was late: the start waited for it (start-up includes the delay)
    assert res.startup_s >= DELAY_S, res.startup_s
    sim = nashnet.simulate(sc)
    assert np.max(np.abs(np.asarray(res.final_estimates) - sim.final_estimates)) <= \
        1e-9 * max(1.0, float(np.max(np.abs(sim.final_estimates))))
