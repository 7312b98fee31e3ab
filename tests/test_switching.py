"""algorithm.switching: the paper's global switch of (NE2) and the per-player local one.

(1) `nashnet simulate energy --json` under each switching equals an independent reimplementation
    written here from the paper's equations (Section IV-A: (NEController1), (NE2), a^Psi_ij;
    a_ij = omega_i abar_ij, Section II-C), in plain numpy, not from nashnet.core.dynamics;
(2) `nashnet run` (players and jammer over Zenoh, lockstep, under attacks) equals `simulate` to
    1e-9 under each switching: the global one needs the jammer's per-step announcement;
(3) a bad value is one line naming algorithm.switching; `theory` says which law it certifies.
"""
import dataclasses
import json
import math
import subprocess
import sys
import tomllib

import numpy as np
import pytest

import nashnet
from nashnet.core import scenario as scn
from nashnet.core.dynamics import Law
from nashnet.core.errors import ScenarioError
from nashnet.runtime.launcher import run

from conftest import energy_dict

# most tests here run the CLI or a networked run as subprocesses
pytestmark = pytest.mark.net


def _cli(*args, timeout=300):
    p = subprocess.run([sys.executable, "-m", "nashnet", *args], capture_output=True, text=True,
                       timeout=timeout, start_new_session=True)
    return p.returncode, p.stdout, p.stderr


def _with_switching(tmp_path, switching):
    """A copy of the bundled energy scenario with ``switching`` set in its [algorithm] table."""
    text = scn.bundled("energy").read_text()
    assert "\n[algorithm]\n" in text and "switching" not in text
    path = tmp_path / f"energy-{switching}.toml"
    path.write_text(text.replace("\n[algorithm]\n", f'\n[algorithm]\nswitching = "{switching}"\n'))
    return path


# ------------------------------------------------- the paper's law, written again from the paper

def paper_energy(spec: dict, intervals: list, switching: str, tol: float = 1e-6):
    """The energy game of Section V-A under (NEController1)-(NE2), forward Euler with step h.

    J_i(x) = a_i (x_i - b_i)^2 + (c sum_j x_j + d) x_i, so grad_i J_i = 2 a_i (x_i - b_i) + c sum x
    + d + c x_i. Player i's estimate x^i: x^i(k+1) = x^i + h (-R_i^T grad_i J_i(x^i) + e^i), with
      normal law  e^i = -kappa sum_j a_ij (x^i - x^j),  a_ij = omega_i abar_ij, omega^T Lbar = 0;
      attack law  e^i = sum_j a^Psi_ij (x^j - x^i),     a^Psi_ij = 1 for an edge (i, j) not denied.
    global: the attack law for every player while any channel is denied at t_k ([t_{2k+1},
    t_{2k+2}) in the paper); local: for player i while one of its own in-edges is denied."""
    g, alg = spec["game"], spec["algorithm"]
    a, b, c, d = np.array(g["a"], float), np.array(g["b"], float), float(g["c"]), float(g["d"])
    N = len(b)
    kappa, h = float(alg["kappa"]), float(alg["step"])
    steps = int(round(float(alg["duration"]) / h))
    Abar = np.zeros((N, N))
    for i, j in spec["graph"]["edges"]:
        Abar[i - 1, j - 1] = 1.0
    Lbar = np.diag(Abar.sum(axis=1)) - Abar
    w, V = np.linalg.eig(Lbar.T)  # omega: left eigenvector of Lbar for eigenvalue 0, sum 1
    omega = np.real(V[:, np.argmin(np.abs(w))])
    omega = omega / omega.sum()
    A = omega[:, None] * Abar
    # the NE: grad_i J_i(x) = 0 for every i, a linear system
    x_star = np.linalg.solve(np.diag(2 * a + c) + c * np.ones((N, N)), 2 * a * b - d)
    X = np.empty((N, N))  # row i: x^i
    for i in range(N):
        others = iter(alg["init_others"])
        for j in range(N):
            X[i, j] = alg["init_own"][i] if j == i else next(others)
    # denied at step k: t_k = k h lies in [start, start + duration) of an interval on that edge
    denied = np.zeros((steps, N, N), bool)  # [k, i, j]: channel (i, j) denied at t_k
    for iv in intervals:
        (i, j), start, dur = iv["edge"], iv["start"], iv["duration"]
        for k in range(steps):
            if start <= k * h < start + dur:
                denied[k, i - 1, j - 1] = True
    err = np.empty(steps + 1)
    scale = math.sqrt(N) * np.linalg.norm(x_star)
    for k in range(steps + 1):
        err[k] = np.linalg.norm(X - x_star) / scale
        if k == steps:
            break
        Xn = np.empty_like(X)
        network_attacked = denied[k].any()
        for i in range(N):
            xi = X[i]
            own_attacked = denied[k, i].any()
            if (network_attacked if switching == "global" else own_attacked):
                e = sum(((Abar[i, j] > 0 and not denied[k, i, j]) * (X[j] - xi) for j in range(N)), np.zeros(N))
            else:
                e = -kappa * sum((A[i, j] * (xi - X[j]) for j in range(N)), np.zeros(N))
            grad_i = 2 * a[i] * (xi[i] - b[i]) + c * xi.sum() + d + c * xi[i]
            e[i] -= grad_i
            Xn[i] = xi + h * e
        X = Xn
    below = np.flatnonzero(err < tol)
    return {"x_star": x_star, "final": X, "error": err, "denied": denied,
            "time_to_tol": float(below[0] * h) if len(below) else None}


@pytest.fixture(scope="module")
def energy_spec():
    spec = tomllib.loads(scn.bundled("energy").read_text())
    code, out, err = _cli("schedule", "energy", "--json")
    assert code == 0, err
    return spec, json.loads(out)["intervals"]


@pytest.mark.parametrize("switching", ["global", "local", None], ids=["global", "local", "default"])
def test_simulate_energy_equals_the_paper_written_again(tmp_path, energy_spec, switching):
    spec, intervals = energy_spec
    target = "energy" if switching is None else str(_with_switching(tmp_path, switching))
    code, out, err = _cli("simulate", target, "--json", "--no-baseline")
    assert code == 0, err
    got = json.loads(out)
    law = switching or "global"  # the default is the paper's law
    assert got["switching"] == law
    ref = paper_energy(spec, intervals, law)
    sc = nashnet.load_scenario(target if switching else scn.bundled("energy"))
    # the schedule read back through the CLI gives the core's own step mask
    col = {e: c for c, e in enumerate(sc.edge_index())}
    assert np.array_equal(np.stack([ref["denied"][:, i - 1, j - 1] for (i, j) in col], axis=1), sc.denied())
    assert np.abs(np.array(got["ne"]) - ref["x_star"]).max() <= 1e-12 * np.abs(ref["x_star"]).max()
    F = np.array(got["final_estimates"])
    assert np.abs(F - ref["final"]).max() <= 1e-12 * np.abs(ref["final"]).max()
    assert abs(got["relative_error"] - ref["error"][-1]) <= 1e-12
    assert got["time_to_tol"] == ref["time_to_tol"] and got["time_to_tol"] is not None
    assert got["steps"] == len(ref["error"]) - 1


def test_the_two_switchings_are_different_laws(energy_spec):
    """Under the energy schedule some steps deny a channel while other players' in-edges are all
    up: there the global switch moves those players to the attack law and the local one does not."""
    spec, intervals = energy_spec
    g, loc = paper_energy(spec, intervals, "global"), paper_energy(spec, intervals, "local")
    hit = g["denied"].any(axis=2)  # [k, i]: player i has a denied in-edge
    assert np.any(hit.any(axis=1) & ~hit.all(axis=1))
    assert np.abs(g["final"] - loc["final"]).max() > 1e-9 * np.abs(g["final"]).max()
    assert g["time_to_tol"] != loc["time_to_tol"]
    sim = {s: nashnet.simulate(nashnet.load_scenario(scn.bundled("energy")).with_changes(switching=s))
           for s in ("global", "local")}
    # SimResult.attacked: players under the attack law at t_k, all of them (global) or the hit ones
    steps = len(hit)
    assert np.array_equal(sim["global"].sim.attacked[:steps], 5 * hit.any(axis=1))
    assert np.array_equal(sim["local"].sim.attacked[:steps], hit.sum(axis=1))


# ------------------------------------------------------------------------------- networked

def _assert_run_equals_simulate(res, sc):
    sim = nashnet.simulate(sc, tol=res.tol)
    assert res.ok, res.problems
    F, S = np.asarray(res.final_estimates), np.asarray(sim.final_estimates)
    assert np.abs(F - S).max() <= 1e-9 * np.abs(S).max()
    assert np.all(np.isfinite(res.error)) and np.abs(res.error - sim.error).max() <= 1e-9 * sim.error.max()
    assert res.time_to_tol == sim.time_to_tol
    assert res.to_dict()["switching"] == sc.law.switching
    return sim


@pytest.mark.parametrize("switching", ["global", "local"])
def test_lockstep_run_through_the_jammer_equals_simulate(tmp_path, switching):
    d = energy_dict(duration=6.0, attack=True)
    d["algorithm"]["switching"] = switching
    sc = nashnet.scenario_from_dict(d)
    other = nashnet.simulate(sc.with_changes(switching="local" if switching == "global" else "global"))
    res = run(sc, out_dir=tmp_path, record=False, timeout=180)
    sim = _assert_run_equals_simulate(res, sc)
    # the run is not the other law's: the switchings really differ on this schedule
    assert np.abs(np.asarray(res.final_estimates) - np.asarray(other.final_estimates)).max() > 1e-6
    assert res.messages["dropped"] == sim.denied_pairs > 0
    # each player counted its steps under the attack law: the simulator's attacked, summed
    law_steps = sum(r["attack_law_steps"] for role, r in res.reports.items() if role.startswith("player/"))
    assert law_steps == int(sim.sim.attacked[:-1].sum())


# ------------------------------------------------------------------- errors and theory

def test_a_bad_switching_is_one_line_naming_the_field(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(_with_switching(tmp_path, "global").read_text().replace('"global"', '"sometimes"'))
    code, out, err = _cli("simulate", str(bad))
    assert code == 2 and out == ""
    line = err.strip()
    assert "\n" not in line and "algorithm.switching" in line and "global, local" in line, line
    code, out, err = _cli("simulate", str(bad), "--json")  # the same line, as the one JSON object
    assert code == 2 and json.loads(out) == {"ok": False, "problems": [line.removeprefix("nashnet: error: ")]}
    with pytest.raises(ScenarioError, match="algorithm.switching"):
        Law(switching="both")
    d = energy_dict()
    d["algorithm"]["switching"] = 1
    with pytest.raises(ScenarioError, match="algorithm.switching"):
        nashnet.scenario_from_dict(d)


def test_theory_certifies_the_law_that_is_simulated():
    base = nashnet.load_scenario(scn.bundled("energy"))
    th = {s: nashnet.theory(base.with_changes(switching=s)) for s in ("global", "local")}
    assert nashnet.theory(base).to_dict()["switching"] == "global"
    assert th["global"].c == th["local"].c and th["global"].c_mixed == th["local"].c_mixed
    assert th["local"].c_mixed > th["global"].c > 0  # kappa L rows next to the attack rows
    for s, c in (("global", th["global"].c), ("local", th["local"].c_mixed)):
        t = th[s]
        assert t.to_dict()["switching"] == s and any(f"certifies the {s} switch" in m for m in t.messages)
        r = t.iota / math.sqrt(5)
        Qb = 2 * np.array([[c - t.epsilon / 5, c + r], [c + r, c + t.iota]])  # alpha = beta = 1
        assert t.lambda_b == pytest.approx(np.linalg.norm(Qb, 2), rel=1e-12)
    assert th["local"].lambda_b > th["global"].lambda_b
    code, out, err = _cli("theory", str(scn.bundled("energy")), "--json")
    assert code == 0 and json.loads(out)["switching"] == "global"


def test_the_simulator_models_what_a_network_announces():
    """``announced``: the steps at which the network was told some channel is denied. The default
    is the paper's (any denied edge); with nothing announced the global switch falls back to a
    player's own evidence, which is the local switch."""
    from nashnet.core.dynamics import simulate_arrays

    sc = nashnet.scenario_from_dict(energy_dict(duration=3.0))
    denied = np.random.default_rng(3).random((sc.steps, len(sc.graph.edges))) < 0.2

    def run_(switching, **kw):
        law = dataclasses.replace(sc.law, switching=switching)
        return simulate_arrays(sc.game, sc.graph, law, denied, sc.X0, sc.x_star, **kw)

    paper = run_("global")
    assert np.array_equal(run_("global", announced=denied.any(axis=1)).final, paper.final)
    silent = run_("global", announced=np.zeros(sc.steps, bool))
    assert np.array_equal(silent.final, run_("local").final)
    assert not np.allclose(silent.final, paper.final)
    with pytest.raises(ValueError, match="announced"):
        run_("global", announced=np.zeros(3, bool))
