"""Attack behaviours (nashnet.core.behaviour): the registry, ``drop`` equal to the schedule's
denied_at on random schedules, a registered behaviour (tests/even_steps_behaviour.py) read the
same by the simulator's mask and by the jammer of a networked run, and a behaviour the simulator
cannot model refused rather than run with another meaning."""
import os
from pathlib import Path

import numpy as np
import pytest

import nashnet
from nashnet.core import behaviour as behave
from nashnet.core import schedule as sched
from nashnet.core.behaviour import DROP, FORWARD, Behaviour, Decision, UnsupportedBehaviour
from nashnet.core.errors import ScenarioError

from conftest import PAPER_EDGES, energy_dict, registered

EDGES = [tuple(e) for e in PAPER_EDGES]
TOY = "even_steps_behaviour"


@pytest.fixture
def even_steps():
    """The example behaviour registered (by importing its module) and forgotten after."""
    yield from registered(TOY, behave.BEHAVIOURS, "even_steps", behave.unregister_behaviour)


def with_behaviour(name, **kw):
    d = energy_dict(**kw)
    d["attack"]["behaviour"] = name
    return nashnet.scenario_from_dict(d)


def random_schedules(n=6, horizon=20.0):
    for seed in range(n):
        yield sched.random(EDGES, seed=seed, N0=1 + seed % 3, Tf=0.7 + 0.2 * seed, T0=0.1 + 0.1 * seed,
                           Ta=1.5 + 0.5 * seed, horizon=horizon)


# ----------------------------------------------------------------------- the registry

def test_unknown_behaviour_is_one_line_naming_the_field_and_the_known_ones(even_steps):
    with pytest.raises(ScenarioError, match=r"^attack\.behaviour: unknown 'delay'; allowed: drop, even_steps$"):
        with_behaviour("delay")
    with pytest.raises(ScenarioError, match=r"^attack\.behaviour: expected a name, got 3; allowed: drop, "
                                            r"even_steps$"):
        with_behaviour(3)
    with pytest.raises(ScenarioError, match=r"^attack\.behaviour: cannot import module 'no_such_mod_x'"):
        with_behaviour("no_such_mod_x:even_steps")
    with pytest.raises(ScenarioError, match=r"^attack\.behaviour: module 'os' registered no behaviour 'path'; "
                                            r"allowed: drop, even_steps$"):
        with_behaviour("os:path")
    # the field is allowed in every attack kind's table, and only there
    d = energy_dict(attack=False)
    d["attack"]["behaviour"] = "even_steps"
    assert nashnet.scenario_from_dict(d).behaviour is even_steps
    d["algorithm"]["behaviour"] = "drop"
    with pytest.raises(ScenarioError, match=r"^algorithm\.behaviour: unknown field"):
        nashnet.scenario_from_dict(d)


def test_register_once_unregister_and_it_is_unknown_again(even_steps):
    assert with_behaviour("even_steps").behaviour is even_steps
    with pytest.raises(ValueError, match="already registered"):
        behave.register_behaviour("even_steps", even_steps)
    with pytest.raises(ValueError, match="a name like 'drop'"):
        behave.register_behaviour("two words", even_steps)
    with pytest.raises(ValueError, match="expected a Behaviour instance"):
        behave.register_behaviour("cls", type(even_steps))
    behave.unregister_behaviour("even_steps")
    try:
        with pytest.raises(ScenarioError, match=r"^attack\.behaviour: unknown 'even_steps'; allowed: drop$"):
            with_behaviour("even_steps")
    finally:
        behave.register_behaviour("even_steps", even_steps)


def test_the_default_is_drop_and_keeps_the_contract():
    sc = nashnet.scenario_from_dict(energy_dict())
    assert sc.behaviour is behave.BEHAVIOURS["drop"] and sc.behaviour.name == "drop"
    explicit = with_behaviour("drop")
    # the same mask as the schedule's own step definition, the same built-schedule digest
    assert np.array_equal(sc.denied(), sched.denied_steps(sc.schedule, sc.law.h, sc.steps, sc.edge_index()))
    assert np.array_equal(explicit.denied(), sc.denied()) and sc.denied().any()
    assert explicit.schedule_digest() == sc.schedule_digest() == sched.denied_digest(sc.schedule, sc.law.h, sc.steps)


# ------------------------------------------------------------------- drop is today's jammer

def test_drop_is_denied_at_on_random_schedules():
    drop = behave.BEHAVIOURS["drop"]

    class DecideOnly(Behaviour):  # drop's decision, through the generic derivation (no fast path)
        def decide(self, denied, edge, k):
            return DROP if edge in denied else FORWARD

    slow = DecideOnly()
    h, steps = 0.01, 2000
    for s in random_schedules():
        today = np.array([[e in sched.denied_at(s, h, k) for e in EDGES] for k in range(steps)])
        assert today.any() and not today.all()
        assert np.array_equal(behave.denied_mask(s, drop, h, steps, EDGES), today)
        assert np.array_equal(behave.denied_mask(s, slow, h, steps, EDGES), today)
        for k in range(0, steps, 7):  # the jammer's question, per step, and the per-edge decision
            d = sched.denied_at(s, h, k)
            assert drop.dropped(d, k, EDGES) == d == slow.dropped(d, k, EDGES)
            assert all(drop.decide(d, e, k) == (DROP if e in d else FORWARD) for e in EDGES)


# --------------------------------------------------------- a registered behaviour, everywhere

def test_a_registered_behaviour_is_the_simulators_mask(even_steps):
    sc, drop = with_behaviour("even_steps"), with_behaviour("drop")
    base, mask = drop.denied(), sc.denied()
    even = (np.arange(sc.steps) % 2 == 0)[:, None]
    assert np.array_equal(mask, base & even)
    assert 0 < mask.sum() < base.sum()
    # the simulator reads it: fewer drops, another trajectory, and its count of denied pairs
    a, b = nashnet.simulate(sc), nashnet.simulate(drop)
    assert a.denied_pairs == int(mask.sum()) != b.denied_pairs
    assert np.abs(np.asarray(a.final_estimates) - np.asarray(b.final_estimates)).max() > 1e-6
    # processes that built another behaviour's decisions would not agree on the schedule
    assert sc.schedule_digest() != drop.schedule_digest()


def test_a_behaviour_the_simulator_cannot_model_is_refused(even_steps):
    class Delay(Behaviour):
        kinds = frozenset({"forward", "drop", "delay"})

        def decide(self, denied, edge, k):
            return Decision("delay", 2) if edge in denied else FORWARD

    class Lies(Behaviour):  # says it only drops, then decides a delay
        def decide(self, denied, edge, k):
            return Decision("delay", 1) if edge in denied else FORWARD

    behave.register_behaviour("delay2", Delay())
    behave.register_behaviour("lies", Lies())
    try:
        sc = with_behaviour("delay2")  # a valid scenario: a jammer that delays could run it
        with pytest.raises(UnsupportedBehaviour, match=r"^attack\.behaviour: 'delay2' may delay a message, which "
                                                       r"the simulator cannot model"):
            nashnet.simulate(sc)
        with pytest.raises(UnsupportedBehaviour, match=r"^attack\.behaviour: 'lies' decided "
                                                       r"Decision\(kind='delay', steps=1\) for edge \[\d, \d\]"):
            nashnet.simulate(with_behaviour("lies"))
        with pytest.raises(UnsupportedBehaviour, match="which the jammer cannot model"):
            behave.check_maskable(sc.behaviour, "the jammer")
    finally:
        behave.unregister_behaviour("delay2")
        behave.unregister_behaviour("lies")


@pytest.mark.net
def test_a_networked_run_carries_out_the_registered_behaviour(even_steps, tmp_path, monkeypatch):
    """The jammer process imports the behaviour's module (named in the scenario) and drops what
    the simulator's mask drops: lockstep equals simulate to 1e-9."""
    here = str(Path(__file__).resolve().parent)
    monkeypatch.setenv("PYTHONPATH", here + os.pathsep + os.environ.get("PYTHONPATH", ""))
    sc = with_behaviour(f"{TOY}:even_steps", duration=3.0)
    assert sc.behaviour is even_steps
    drop = nashnet.simulate(with_behaviour("drop", duration=3.0))
    res = nashnet.run(sc, out_dir=tmp_path, record=False, timeout=120)
    sim = nashnet.simulate(sc, tol=res.tol)
    assert res.ok, res.problems
    F, S = np.asarray(res.final_estimates), np.asarray(sim.final_estimates)
    assert np.abs(F - S).max() <= 1e-9 * np.abs(S).max()
    assert np.abs(res.error - sim.error).max() <= 1e-9 * sim.error.max()
    # it dropped the behaviour's pairs, not the schedule's
    assert res.messages["dropped"] == sim.denied_pairs == int(sc.denied().sum()) > 0
    assert sim.denied_pairs < drop.denied_pairs
    assert np.abs(S - np.asarray(drop.final_estimates)).max() > 1e-6


def test_with_no_jammer_only_drop_is_allowed(even_steps):
    d = energy_dict(attack=False, jammer=False)
    assert nashnet.scenario_from_dict(d).behaviour.name == "drop"
    d["attack"]["behaviour"] = "even_steps"
    with pytest.raises(ScenarioError, match=r"^attack\.behaviour: 'even_steps', but runtime\.jammer = false"):
        nashnet.scenario_from_dict(d)


def test_worst_scores_each_candidate_schedule_under_the_scenarios_behaviour(even_steps):
    """`nashnet worst` simulates its candidate schedules through the same mask as the simulator:
    under even_steps a schedule's decay rate is the one `simulate` gives, not drop's."""
    from nashnet.reproduce import metrics
    from nashnet.reproduce.worst import Search

    rates = {}
    for name in ("drop", "even_steps"):
        sc = with_behaviour(name, duration=20.0)
        search = Search(sc, "resilient", budget=1.0)
        (rates[name],) = search.rates([search.sc.schedule])
        sim = nashnet.simulate(search.sc, compare_baseline=False)
        assert rates[name] == pytest.approx(metrics.decay_rate(search.t, sim.error), rel=1e-9), name
    assert rates["drop"] != rates["even_steps"]
