"""The schedule is part of the agreement: every process compares the digest of the denied (edge,
step) pairs it built with the coordinator's (in the start), not only the scenario's input."""
import os
import textwrap

import numpy as np
import pytest

import nashnet
from nashnet.core import schedule as sched

from conftest import energy_dict

EDGES = [(2, 1), (3, 2), (1, 3)]


def intervals(*items):
    return sched.Schedule.from_intervals([{"edge": list(e), "start": s, "duration": d} for e, s, d in items],
                                         EDGES, 10.0)


def test_the_digest_is_of_the_denied_pairs_not_of_the_intervals():
    h, steps = 0.01, 1000
    one = intervals(((2, 1), 1.0, 0.5))
    two = intervals(((2, 1), 1.0, 0.245), ((2, 1), 1.25, 0.25))  # the same steps, in two intervals
    between = intervals(((2, 1), 1.0, 0.5), ((3, 2), 3.001, 0.002))  # plus one between two steps
    assert sched.denied_digest(one, h, steps) == sched.denied_digest(two, h, steps) == \
        sched.denied_digest(between, h, steps)
    later = intervals(((2, 1), 1.01, 0.5))  # one step later
    other = intervals(((3, 2), 1.0, 0.5))  # another edge
    digests = {sched.denied_digest(s, h, steps) for s in (one, later, other, sched.Schedule.none(EDGES, 10.0))}
    assert len(digests) == 4
    # beyond the run's last step nothing counts
    assert sched.denied_digest(intervals(((2, 1), 20.0, 1.0)), h, steps) == \
        sched.denied_digest(sched.Schedule.none(EDGES, 10.0), h, steps)


def test_equal_digests_exactly_when_the_denied_matrices_are_equal():
    rng = np.random.default_rng(7)
    h, steps = 0.01, 400
    built = []
    for _ in range(200):
        items = [(EDGES[e], round(float(rng.uniform(0, 4)), 3), round(float(rng.uniform(0, 0.3)), 3))
                 for e in rng.permutation(3)[:rng.integers(0, 4)]]  # at most one interval an edge
        s = intervals(*items)
        built.append((sched.denied_digest(s, h, steps), sched.denied_steps(s, h, steps, EDGES).tobytes()))
    by_digest, by_matrix = {}, {}
    for d, m in built:
        by_digest.setdefault(d, set()).add(m)
        by_matrix.setdefault(m, set()).add(d)
    assert all(len(v) == 1 for v in by_digest.values()) and all(len(v) == 1 for v in by_matrix.values())
    assert len(by_digest) > 50  # the draws were different enough to mean something


SHIM = textwrap.dedent('''
    """Test-only: in the one process named by SKEW_SCHEDULE_OF, numpy's default_rng draws
    another stream from the same seed (what another numpy version may do)."""
    import os

    def _role():
        try:
            with open("/proc/self/cmdline", "rb") as f:
                argv = [a.decode() for a in f.read().split(b"\\0") if a]
        except OSError:
            return None
        if "nashnet.runtime.child" not in argv:
            return None
        cmd = argv[argv.index("nashnet.runtime.child") + 1]
        return f"player/{argv[argv.index('--id') + 1]}" if cmd == "player" else cmd

    if os.environ.get("SKEW_SCHEDULE_OF") and _role() == os.environ["SKEW_SCHEDULE_OF"]:
        import numpy.random

        _real = numpy.random.default_rng
        numpy.random.default_rng = lambda seed=None, *a, **k: _real(None if seed is None else seed + 1, *a, **k)
''')


@pytest.mark.net
@pytest.mark.parametrize("skewed", ["player/2", "jammer"])
def test_a_process_that_built_another_schedule_refuses_the_run_and_is_named(tmp_path, monkeypatch, skewed):
    sc = nashnet.scenario_from_dict(energy_dict(duration=2.0))
    d = energy_dict(duration=2.0)
    d["attack"]["seed"] += 1  # what the skewed process's generator draws instead
    assert nashnet.scenario_from_dict(d).schedule_digest() != sc.schedule_digest()  # the premise
    (tmp_path / "shim").mkdir()
    (tmp_path / "shim" / "sitecustomize.py").write_text(SHIM)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(tmp_path / "shim"), os.environ.get("PYTHONPATH", "")]))
    monkeypatch.setenv("SKEW_SCHEDULE_OF", skewed)  # the launcher's children inherit both
    with pytest.raises(RuntimeError) as e:
        nashnet.run(sc, out_dir=tmp_path / "out", record=False, timeout=120)
    msg = str(e.value)
    assert msg.startswith(f"{skewed} "), msg  # "player/2 gave up: ..." or "... exited with code 1: ..."
    assert "attack schedule I built" in msg and sc.schedule_digest() in msg, msg
