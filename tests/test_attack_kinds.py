"""Schedule kinds (nashnet.core.attack_kinds): the built-in four through the registry, a
registered kind (tests/burst_schedule.py) read by the simulator and by every process of a
networked run, and its fields validated with the scenario's one-line errors."""
import os
import sys
from pathlib import Path

import numpy as np
import pytest

import nashnet
from nashnet.core import attack_kinds
from nashnet.core.errors import ScenarioError

from conftest import energy_dict, registered

TOY = "burst_schedule"


@pytest.fixture
def burst():
    """The example kind registered (by importing its module) and forgotten after."""
    yield from registered(TOY, attack_kinds.SCHEDULES, "burst", attack_kinds.unregister_schedule)


def with_attack(kind="burst", duration=6.0, **fields):
    d = energy_dict(duration=duration)
    d["attack"] = {"kind": kind, **fields}
    return nashnet.scenario_from_dict(d)


BURSTS = {"edges": [[2, 1], [1, 5]], "start": 0.5, "length": 0.3, "every": 1.0, "count": 4}


def test_the_builtin_kinds_are_the_registry():
    assert list(attack_kinds.SCHEDULES) == ["none", "intervals", "periodic", "random"]
    with pytest.raises(ScenarioError, match=r"^attack\.kind: unknown 'bursts'; allowed: none, intervals, periodic, "
                                            r"random$"):
        with_attack("bursts")
    with pytest.raises(ScenarioError, match=r"^attack\.Tf: unknown field; allowed here: behaviour, duty, edges, kind, period, phase$"):
        with_attack("periodic", period=1.0, duty=0.5, Tf=2.0)


def test_a_registered_kind_is_the_simulators_schedule(burst):
    sc = with_attack(**BURSTS)
    mask, h = sc.denied(), sc.law.h
    cols = [i for i, e in enumerate(sc.edge_index()) if list(e) in BURSTS["edges"]]
    k = np.arange(sc.steps)
    on = np.zeros(sc.steps, bool)  # from the fields, not from the kind's code
    for m in range(BURSTS["count"]):
        s = BURSTS["start"] + m * BURSTS["every"]
        on |= (k >= round(s / h)) & (k < round((s + BURSTS["length"]) / h))
    assert np.array_equal(mask[:, cols], np.repeat(on[:, None], len(cols), axis=1))
    assert not mask[:, [i for i in range(mask.shape[1]) if i not in cols]].any()
    res = nashnet.simulate(sc)
    assert res.sim.denied_pairs == int(mask.sum()) == 4 * 30 * 2
    assert res.relative_error < res.sim.error[0]


def test_its_fields_are_validated_with_one_line_errors(burst):
    with pytest.raises(ScenarioError, match=r"^attack\.lenght: unknown field; allowed here: behaviour, count, "
                                            r"edges, every, kind, length, start$"):
        with_attack(**{**BURSTS, "lenght": 0.3})
    with pytest.raises(ScenarioError, match=r"^attack\.length: 1 s bursts 1 s apart overlap"):
        with_attack(**{**BURSTS, "length": 1.0})
    with pytest.raises(ScenarioError, match=r"^attack\.count: expected an integer"):
        with_attack(**{**BURSTS, "count": 2.5})
    with pytest.raises(ScenarioError, match=r"^attack\.edges: \[3, 1\] is not an edge"):
        with_attack(**{**BURSTS, "edges": [[3, 1]]})
    with pytest.raises(ScenarioError, match=r"^attack\.every: 0.001 is shorter than one step"):
        with_attack(**{**BURSTS, "every": 0.001, "length": 0.0005})


def test_module_colon_name_imports_the_module_and_errors_name_the_field():
    sys.modules.pop(TOY, None)
    try:
        sc = with_attack(f"{TOY}:burst", **BURSTS)
        assert sc.raw["attack"]["kind"] == f"{TOY}:burst" and sc.denied().any()
    finally:
        attack_kinds.SCHEDULES.pop("burst", None)
        sys.modules.pop(TOY, None)
    with pytest.raises(ScenarioError, match=r"^attack\.kind: cannot import module 'no_such_module_x'"):
        with_attack("no_such_module_x:burst")
    with pytest.raises(ScenarioError, match=r"^attack\.kind: module 'json' registered no schedule kind 'burst'"):
        with_attack("json:burst")
    with pytest.raises(ScenarioError, match=r"^attack\.kind: expected a name, got 3"):
        with_attack(3)


def test_register_once_unregister_and_it_is_unknown_again(burst):
    with pytest.raises(ValueError, match="already registered"):
        attack_kinds.register_schedule("burst", (), burst.build)
    with pytest.raises(ValueError, match="a schedule kind is a name"):
        attack_kinds.register_schedule("two words", (), burst.build)
    attack_kinds.unregister_schedule("burst")
    with pytest.raises(ScenarioError, match=r"^attack\.kind: unknown 'burst'"):
        with_attack(**BURSTS)
    attack_kinds.register_schedule("burst", burst.fields - attack_kinds.COMMON_FIELDS, burst.build)


@pytest.mark.net
def test_a_networked_run_builds_the_registered_kind_in_every_process(burst, tmp_path, monkeypatch):
    """Each process imports the kind's module (named in the scenario) and builds the schedule
    itself; their built-schedule digests agree, and lockstep equals simulate to 1e-9."""
    here = str(Path(__file__).resolve().parent)
    monkeypatch.setenv("PYTHONPATH", here + os.pathsep + os.environ.get("PYTHONPATH", ""))
    sc = with_attack(f"{TOY}:burst", duration=3.0, **BURSTS)
    res = nashnet.run(sc, out_dir=tmp_path, record=False, timeout=120)
    sim = nashnet.simulate(sc, tol=res.tol)
    assert res.ok, res.problems
    F, S = np.asarray(res.final_estimates), np.asarray(sim.final_estimates)
    assert np.abs(F - S).max() <= 1e-9 * np.abs(S).max()
    assert res.messages["dropped"] == sim.denied_pairs == int(sc.denied().sum()) > 0
