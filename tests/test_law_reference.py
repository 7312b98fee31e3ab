"""The law in one place: dynamics.euler_step is the reference; the faster forms (PlayerRule.step,
simulate_arrays, FloatStep, simulate_batch, exact.step_map) are checked against it when imported
or built."""
import numpy as np
import pytest

from nashnet.core import dynamics as D
from nashnet.core.dynamics import Law, LawMismatch, check_law, euler_step


def test_euler_step_by_hand():
    """Two in-neighbours, scalar game slice: every term computed from the law's text."""
    x = np.array([1.0, 2.0, -1.0])
    nbr = np.array([[3.0, 0.0, 1.0], [-2.0, 4.0, 2.0]])
    w = np.array([0.5, 0.25])
    grad = lambda v: np.array([3.0 * v[1]])  # noqa: E731 - player owns coordinate 1
    own = slice(1, 2)
    normal = Law(kappa=4.0, h=0.1)
    got, _ = euler_step(normal, w, x, nbr, [True, True], False, grad, own)
    want = x + 0.1 * (4.0 * 0.5 * (nbr[0] - x) + 4.0 * 0.25 * (nbr[1] - x) - np.array([0, 6.0, 0]))
    assert np.allclose(got, want, rtol=0, atol=1e-14)
    # attack law (one in-edge denied): gain on the edge that delivered, 0 on the denied one
    att = Law(kappa=4.0, h=0.1, attack_gain=2.0)
    got, _ = euler_step(att, w, x, nbr, [True, False], False, grad, own)
    assert np.allclose(got, x + 0.1 * (2.0 * (nbr[0] - x) - np.array([0, 6.0, 0])), rtol=0, atol=1e-14)
    # global switching: all edges up but the network attacked -> attack law; local -> normal law
    g, _ = euler_step(att, w, x, nbr, [True, True], True, grad, own)
    loc, _ = euler_step(Law(kappa=4.0, h=0.1, attack_gain=2.0, switching="local"), w, x, nbr, [True, True], True,
                        grad, own)
    assert np.allclose(g, x + 0.1 * (2.0 * (nbr[0] - x) + 2.0 * (nbr[1] - x) - np.array([0, 6.0, 0])), atol=1e-14)
    assert np.array_equal(loc, euler_step(normal, w, x, nbr, [True, True], False, grad, own)[0])
    # baseline: the normal law always, a denied row held (hold) or read as zero (zero)
    held = np.array([[9.0, 9.0, 9.0], [7.0, 7.0, 7.0]])
    hold, new_held = euler_step(Law(kind="baseline", kappa=4.0, h=0.1), w, x, nbr, [True, False], True, grad, own,
                                held)
    src = np.array([nbr[0], held[1]])
    assert np.array_equal(new_held, src) and np.array_equal(held[0], [9.0, 9.0, 9.0])  # pure: input untouched
    assert np.allclose(hold, x + 0.1 * (2.0 * (src[0] - x) + 1.0 * (src[1] - x) - np.array([0, 6.0, 0])), atol=1e-14)
    zero, _ = euler_step(Law(kind="baseline", on_loss="zero", kappa=4.0, h=0.1), w, x, nbr, [True, False], True,
                         grad, own)
    assert np.allclose(zero, x + 0.1 * (2.0 * (nbr[0] - x) + 1.0 * (0.0 - x) - np.array([0, 6.0, 0])), atol=1e-14)


def test_the_player_and_the_simulator_are_the_reference_to_the_bit():
    # (this also ran at import; here the probe case is different)
    game, graph, denied, X0 = D.probe_case(seed=11)
    for law in D.LAWS:
        want = D.reference_run(game, graph, law, denied, X0)
        assert D._run_rules(game, graph, law, denied, X0).tobytes() == want.tobytes(), law
        assert D._run_simulator(game, graph, law, denied, X0).tobytes() == want.tobytes(), law


def test_a_form_that_drifts_from_the_law_is_named():
    def drifted(game, graph, law, denied, X0):
        # a fast form where someone changed the attack law's gain and not the reference
        return D._run_simulator(game, graph, Law(**{**law.__dict__, "attack_gain": law.attack_gain * 1.01}),
                                denied, X0)

    with pytest.raises(LawMismatch, match=r"^my_fast_loop disagrees with dynamics.euler_step under Law\(kind='resilient'"):
        check_law("my_fast_loop", drifted)
    check_law("within tolerance", lambda *a: D.reference_run(*a) * (1 + 1e-14), rtol=1e-12)
    with pytest.raises(LawMismatch):
        check_law("to the bit", lambda *a: D.reference_run(*a) * (1 + 1e-14))


def test_every_fast_form_is_checked_when_imported():
    import inspect

    from nashnet.core import exact, floatstep
    from nashnet.reproduce import batch
    for mod, name in ((D, "PlayerRule.step"), (D, "simulate_arrays"), (exact, "exact.step_map"),
                      (batch, "simulate_batch")):
        assert f'check_law("{name}"' in inspect.getsource(mod), name
    assert "euler_step(" in inspect.getsource(floatstep.float_step)  # FloatStep's probe asks the law itself
