"""nashnet reproduce: the batched loop equals the simulator, every experiment's --quick version
checks the paper's claims that hold (and asserts what really happens where one does not), the
files are written, and one networked experiment equals the simulator to 1e-9."""
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

import nashnet
from nashnet.core import schedule as sched
from nashnet.reproduce import batch, metrics
from nashnet.reproduce import experiments as E

from conftest import energy_dict

RERUN = os.path.join(os.path.dirname(sys.executable), "rerun")
LAWS = [("resilient", "hold"), ("baseline", "hold"), ("baseline", "zero")]


def _cli(*args, env=None, timeout=300):
    p = subprocess.run([sys.executable, "-m", "nashnet", *args], capture_output=True, text=True,
                       timeout=timeout, env=env, start_new_session=True)
    return p.returncode, p.stdout, p.stderr


# ------------------------------------------------------------------- pure parts

@pytest.mark.parametrize("kind,on_loss", LAWS)
def test_batched_periodic_loop_equals_the_simulator(kind, on_loss):
    cells = [(2.0, 0.5), (0.7, 0.3), (5.0, 0.9)]
    scs = []
    for P, duty in cells:
        d = energy_dict(duration=12.0)
        d["algorithm"].update(kind=kind, on_loss=on_loss)
        d["attack"] = {"kind": "periodic", "period": P, "duty": duty}
        scs.append(nashnet.scenario_from_dict(d))
    sc = scs[0]
    masks = batch.periodic_masks(sc.edge_index(), [c[0] for c in cells], [c[1] for c in cells],
                                 sc.law.h, sc.steps, sc.duration)
    denied = np.broadcast_to(masks[:, :, None], masks.shape + (len(sc.graph.edges),))
    X, err = batch.simulate_batch(sc.game, sc.graph, sc.law, denied, sc.X0, sc.x_star)
    for b, s in enumerate(scs):
        ref = nashnet.simulate(s)
        assert np.array_equal(masks[b], s.denied()[:, 0])  # the mask is the core's own
        F = np.array(ref.final_estimates)
        assert np.abs(X[b] - F).max() <= 1e-12 * np.abs(F).max()
        assert abs(err[b] - ref.relative_error) <= 1e-12 * ref.relative_error


@pytest.mark.parametrize("kind,on_loss,switching", [(k, o, "global") for k, o in LAWS] + [("resilient", "hold", "local")])
def test_batched_loop_equals_the_simulator_on_random_per_edge_schedules(kind, on_loss, switching):
    scs = []
    for seed in (1, 2, 3):
        d = energy_dict(duration=10.0)
        d["algorithm"].update(kind=kind, on_loss=on_loss, switching=switching)
        d["attack"]["seed"] = seed
        scs.append(nashnet.scenario_from_dict(d))
    sc = scs[0]
    denied = np.stack([s.denied() for s in scs])
    assert not np.all(denied == denied[:, :, :1])  # edges really differ: the per-edge paths are used
    X, _ = batch.simulate_batch(sc.game, sc.graph, sc.law, denied, sc.X0, sc.x_star)
    for b, s in enumerate(scs):
        F = np.array(nashnet.simulate(s).final_estimates)
        assert np.abs(X[b] - F).max() <= 1e-12 * np.abs(F).max()


@pytest.mark.parametrize("kind,on_loss", LAWS + [("pavel", "hold")])
def test_batched_loop_has_the_same_bits_whatever_its_block_of_steps(kind, on_loss, monkeypatch):
    # the mask-derived gains and, with curve, the error norms are taken a block of steps at a time
    d = energy_dict(duration=6.0)
    d["algorithm"].update(kind=kind, on_loss=on_loss)
    scs = [nashnet.scenario_from_dict({**d, "attack": {**d["attack"], "seed": s}}) for s in (1, 2)]
    sc, denied = scs[0], np.stack([s.denied() for s in scs])

    def run():
        return [a.tobytes() for a in batch.simulate_batch(sc.game, sc.graph, sc.law, denied, sc.X0, sc.x_star,
                                                          curve=True)]
    whole = run()
    for blk, cap in ((1, batch.BLOCK_ELEMENTS), (7, batch.BLOCK_ELEMENTS), (10_000, batch.BLOCK_ELEMENTS),
                     (256, 3 * denied.shape[0] * sc.X0.size)):  # the element cap: 3 steps a block
        monkeypatch.setattr(batch, "BLOCK", blk)
        monkeypatch.setattr(batch, "BLOCK_ELEMENTS", cap)
        assert run() == whole, (blk, cap)


def test_batched_loop_refuses_a_game_it_cannot_vectorise():
    sc = nashnet.bundled_scenario("nonquadratic")
    with pytest.raises(ValueError, match="energy, cournot and linear"):
        batch.simulate_batch(sc.game, sc.graph, sc.law, sc.denied(5)[None], sc.X0, sc.x_star)


def test_decay_rate_and_time_to_tol():
    t = np.arange(0, 60, 0.01)
    err = 3.0 * np.exp(-0.4 * t)
    err = np.maximum(err, 1e-15)  # a round-off floor the fit must leave out
    assert metrics.decay_rate(t, err) == pytest.approx(0.4, rel=1e-6)
    assert metrics.time_to(t, err, 1e-6) == pytest.approx(math.log(3e6) / 0.4, abs=0.011)
    assert metrics.time_to(t, err, 1e-20) is None
    assert metrics.decay_rate(t[:5], err[:5]) is None
    assert metrics.decay_rate(t, np.full_like(t, np.nan)) is None


def test_theorem_cell_of_the_loss_map_is_what_the_schedule_measures():
    sc = nashnet.bundled_scenario("lossmap")
    th = E.theorem_cell(sc, 2.0, 0.05)
    assert th.Tf == pytest.approx(2.0) and th.Ta == pytest.approx(20.0)  # Tf = P, Ta = 1/duty
    duty_max = th.lambda_a / (th.lambda_a + th.lambda_b)
    assert 0 < duty_max < 1
    assert E.theorem_cell(sc, 3.0, 0.9 * duty_max).conditions_hold
    assert not E.theorem_cell(sc, 3.0, 1.1 * duty_max).conditions_hold
    # and over a long horizon the core's own measurement gives the same Ta = 1/duty
    s = sched.periodic(sc.edge_index(), 2.0, 0.25, 0.0, 200.0)
    assert sched.measure(s, 1.0, 0.25 * 0.75 * 2.0).Ta == pytest.approx(4.0)


# --------------------------------------------------------- every experiment, --quick

@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    pytest.importorskip("matplotlib", reason="the figures need matplotlib (pip install -e '.[plot]')")
    from nashnet.reproduce import runner

    out = tmp_path_factory.mktemp("reproduce")
    outcomes = runner.reproduce(list(E.EXPERIMENTS), out, quick=True, log=lambda s: None)
    return out, {oc.experiment.name: oc.experiment for oc in outcomes}


@pytest.mark.slow  # the module fixture `quick` runs every quick experiment
def test_quick_writes_every_figure_table_and_the_csv(quick):
    out, exps = quick
    assert list(exps) == list(E.EXPERIMENTS)
    for name in E.EXPERIMENTS:
        png = out / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
        rows = json.loads((out / f"{name}.json").read_text())
        assert rows and all(r["experiment"] == name for r in rows)
        assert (out / f"{name}.md").read_text().startswith("| experiment |")
    md = (out / "results.md").read_text()
    assert all(f"| {n} |" in md for n in E.EXPERIMENTS)
    allrows = [r for e in json.loads((out / "results.json").read_text()) for r in e["rows"]]
    for r in allrows:
        for k in ("ne", "relative_error", "time_to_1e-6", "decay_rate", "eta", "Tf", "Ta", "N0", "T0",
                  "conditions_hold", "network_max_rel_diff"):
            assert k in r
    lines = (out / "lossmap.csv").read_text().splitlines()
    P, D, _ = E.lossmap_grid(True)
    assert lines[0].startswith("period_s,duty,law") and len(lines) == 1 + 3 * len(P) * len(D)
    import csv
    cells = list(csv.DictReader(lines))
    assert {"rho", "exact_rate", "period_steps", "on_steps", "degenerate"} <= set(cells[0])
    for c in cells:  # exact_rate is -ln(rho)/P, P the cell's whole number of steps
        P_s = int(c["period_steps"]) * 0.01
        assert float(c["exact_rate"]) == pytest.approx(-float(c["ln_rho"]) / P_s, rel=1e-5, abs=1e-9)
        assert float(c["rho"]) == pytest.approx(math.exp(float(c["ln_rho"])), rel=1e-6, abs=1e-300)
        assert c["rho_below_1"] == str(int(float(c["ln_rho"]) < -1e-9))


@pytest.mark.slow  # the module fixture `quick` runs every quick experiment
def test_resilient_law_converges_under_attacks_that_meet_the_conditions(quick):
    _, exps = quick
    inside, outside = exps["attacks"].runs
    assert inside.theory.conditions_hold and inside.theory.kappa > inside.theory.kappa_min
    assert inside.sim.time_to_tol is not None and inside.decay_rate > 0
    assert not outside.theory.duration_ok and not outside.theory.conditions_hold
    # as the paper's (b), "large frequency and duration": both bounds fail, not only the duration one
    assert not outside.theory.frequency_ok and outside.theory.mu > 1 and outside.theory.Tf < outside.theory.Tf_min
    # outside the conditions it is far slower and does not reach 1e-6 in the same time
    assert outside.sim.time_to_tol is None and outside.sim.relative_error > 1e3 * inside.sim.relative_error
    # the paper's own kappa cannot meet them: kappa_min is above 10 for the energy game
    assert exps["energy"].runs[0].theory.kappa_min > 10 and not exps["energy"].runs[0].theory.kappa_ok


@pytest.mark.slow  # the module fixture `quick` runs every quick experiment
def test_larger_kappa_converges_faster(quick):
    runs = quick[1]["gain"].runs
    kappas = [r.scenario.law.kappa for r in runs]
    assert kappas == sorted(kappas) and kappas[-1] == pytest.approx(runs[-1].theory.kappa_min)
    rates = [r.decay_rate for r in runs]
    assert all(a < b for a, b in zip(rates, rates[1:])), rates
    errs = [r.sim.relative_error for r in runs]
    assert all(a > b for a, b in zip(errs, errs[1:])), errs


@pytest.mark.slow  # the module fixture `quick` runs every quick experiment
def test_larger_lambda2_converges_faster_though_not_every_added_link_helps(quick):
    runs = quick[1]["topology"].runs
    by_l2 = sorted(runs, key=lambda r: r.scenario.graph.lambda2)
    rates = [r.decay_rate for r in by_l2]
    assert all(a < b for a, b in zip(rates, rates[1:])), rates
    # finding: the paper's digraph is the cycle plus [1, 2], yet its lambda2 is smaller, and it is slower
    cycle, paper = runs[0], runs[1]
    assert len(paper.scenario.graph.edges) > len(cycle.scenario.graph.edges)
    assert paper.scenario.graph.lambda2 < cycle.scenario.graph.lambda2 and paper.decay_rate < cycle.decay_rate


@pytest.mark.slow  # the module fixture `quick` runs every quick experiment
def test_fewer_players_converge_faster(quick):
    runs = quick[1]["players"].runs
    assert [r.scenario.N for r in runs] == [3, 5, 10]
    rates = [r.decay_rate for r in runs]
    assert rates[0] > rates[1] > rates[2] > 0, rates
    assert runs[0].sim.time_to_tol < runs[1].sim.time_to_tol < runs[2].sim.time_to_tol


@pytest.mark.slow  # the module fixture `quick` runs every quick experiment
def test_the_baseline_holding_the_last_estimate_converges_only_zero_fails(quick):
    # the paper says the baseline fails under attack; that is true of the `zero` reading only
    for name in ("comparison", "motivating"):
        exp = quick[1][name]
        hold, zero = exp.run("baseline, on_loss = hold"), exp.run("baseline, on_loss = zero")
        resilient = exp.runs[-1]
        assert resilient.sim.time_to_tol is not None
        assert hold.sim.time_to_tol is not None, name
        assert zero.sim.time_to_tol is None and zero.sim.relative_error > 0.1, name
    assert quick[1]["motivating"].runs[0].sim.time_to_tol is not None  # no attacks: the baseline converges


@pytest.mark.slow  # the module fixture `quick` runs every quick experiment
def test_nonquadratic_ne_is_computed_from_the_printed_costs(quick):
    run = quick[1]["nonquadratic"].runs[0]
    game, x = run.scenario.game, np.array(run.sim.ne)
    assert np.abs(game.F(x)).max() < 1e-10
    printed = np.array([-4.6589, 4.1589, 0.0, -2.0, 2.5])  # the paper's printed NE is not a root of F
    assert np.abs(game.F(printed)).max() > 0.1
    assert run.sim.relative_error < 1e-3 * run.sim.error[0] and run.decay_rate > 0


@pytest.mark.slow  # the module fixture `quick` runs every quick experiment
def test_lossmap_against_the_theorem(quick):
    exp = quick[1]["lossmap"]
    d = exp.data
    holds = d["theorem"]
    assert holds.any() and not holds.all()
    res, hold, zero = (d["errors"][k] for k, _ in E.LAWS)
    assert np.all(res[holds] < E.TOL)  # the theorem's region: the resilient law converges
    assert np.all(hold[holds] < E.TOL)  # and so does the hold baseline (a finding)
    assert not np.any(zero < E.TOL)  # the zero reading converges nowhere
    assert (res < E.TOL).sum() > (hold < E.TOL).sum()  # beyond the region the resilient law holds out longer
    # the theorem's region is the band duty < lambda_a / (lambda_a + lambda_b)
    D = np.broadcast_to(d["duties"][:, None], holds.shape)
    assert np.array_equal(holds, D < d["duty_max"])


@pytest.mark.slow  # the module fixture `quick` runs every quick experiment
def test_band_experiments_carry_k_seed_bands_into_the_tables(quick):
    out, exps = quick
    rows = {e["name"]: e["rows"] for e in json.loads((out / "results.json").read_text())}
    md = (out / "results.md").read_text().splitlines()
    for name in ("comparison", "gain", "players", "topology"):
        assert rows[name] and len(rows[name]) == len(exps[name].runs)
        for r, run in zip(rows[name], exps[name].runs):
            assert r["seeds"] == E.SEEDS_QUICK
            b = r["decay_rate_band"]
            assert b["p05"] <= b["median"] <= b["p95"], (name, r["run"], b)
            # seed 1 is the bundled schedule: its own fit is the single row's decay rate
            assert run.band["per_seed"][0]["seed"] == 1 == run.scenario.raw["attack"]["seed"]
            assert run.band["per_seed"][0]["decay_rate"] == pytest.approx(r["decay_rate"], rel=1e-5)  # batched: to round-off
            t = r["time_to_1e-6_band"]
            if r["seeds_reached"] == r["seeds"]:
                assert t["p05"] <= t["median"] <= t["p95"]
            line = next(x for x in md if x.startswith(f"| {name} | {r['run'].replace('|', '/')} |"))
            assert f"K = {E.SEEDS_QUICK}: {b['median']:.4f} [{b['p05']:.4f}, {b['p95']:.4f}]" in line
    for name in ("energy", "attacks", "lossmap"):  # one schedule (or a sweep): no band cell
        assert all("seeds" not in r for r in rows[name])
    # at kappa = 10 hold decays faster than the resilient law over the seeds (the finding the docs quote)
    cmp = {r["run"]: r for r in rows["comparison"]}
    assert cmp["baseline, on_loss = hold"]["decay_rate_band"]["median"] > cmp["resilient"]["decay_rate_band"]["median"]
    assert cmp["baseline, on_loss = zero"]["seeds_reached"] == 0


@pytest.mark.slow  # the module fixture `quick` runs every quick experiment
def test_comparison_draws_each_law_distinguishably_with_its_band_in_the_legend(quick):
    from nashnet.reproduce import figures
    plt = figures.pyplot()
    exp = quick[1]["comparison"]
    fig = E.EXPERIMENTS["comparison"].draw(exp, plt)
    ax = fig.axes[-1]  # the error panel
    lines = [ln for ln in ax.get_lines() if "seeds" in str(ln.get_label())]
    assert len(lines) == len(exp.runs) == 4  # hold, zero, [Pavel19TAC]'s law, resilient
    # hold and resilient nearly coincide: different dash patterns and widths keep both visible
    assert len({(str(ln.get_linestyle()), ln.get_linewidth()) for ln in lines}) == 4
    hold = next(ln for ln in lines if ln.get_label().startswith("baseline, on_loss = hold"))
    assert f"{E.SEEDS_QUICK} seeds: rate" in hold.get_label()
    plt.close(fig)


@pytest.mark.slow  # the module fixture `quick` runs every quick experiment
def test_worst_row_is_within_the_bounds_no_faster_than_bundled_and_above_the_guarantee(quick):
    out, exps = quick
    res = exps["worst"].data["results"]
    assert [(r["scenario"], r["law"]) for r in res] == [("energy", "resilient"), ("energy", "hold"),
                                                         ("attacks-inside", "resilient"), ("attacks-inside", "hold")]
    for r in res:
        assert r["bounds_ok"] and r["Tf"] >= r["bounds"]["Tf"] and r["Ta"] >= r["bounds"]["Ta"]
        assert r["decay_rate"] <= r["bundled_decay_rate"] + 1e-12  # the bundled schedule is tried first
    by = {(r["scenario"], r["law"]): r for r in res}
    assert by[("energy", "resilient")]["guaranteed_rate"] is None  # kappa = 10 < kappa_min: no guarantee
    g = by[("attacks-inside", "resilient")]
    assert g["conditions_hold"] and 0 < g["guaranteed_rate"] <= g["decay_rate"]  # the theorem holds, conservatively
    assert by[("attacks-inside", "hold")]["guaranteed_rate"] is None  # the theorem is not about hold
    md = [x for x in (out / "results.md").read_text().splitlines() if x.startswith("| worst |")]
    assert len(md) == 4 and f"eta/2 = {g['guaranteed_rate']:.4f}" in md[2]
    assert f"worst found {g['decay_rate']:.4f}" in md[2]


# ------------------------------------------------------------------- the CLI

@pytest.mark.net
def test_cli_lists_and_rejects_bad_names_in_one_line(tmp_path):
    rc, out, err = _cli("reproduce", "--list")
    assert rc == 0 and all(n in out for n in E.EXPERIMENTS)
    rc, out, err = _cli("reproduce", "energyy", "--out", str(tmp_path))
    assert rc == 2 and err.strip().count("\n") == 0 and "'energyy'" in err and "allowed: all" in err
    rc, out, err = _cli("reproduce", "--out", str(tmp_path))
    assert rc == 2 and "--list" in err and "Traceback" not in err


@pytest.mark.net
def test_cli_without_matplotlib_says_so_in_one_line(tmp_path):
    code = ("import sys; sys.modules['matplotlib'] = None; from nashnet.cli import main; "
            f"sys.exit(main(['reproduce', 'energy', '--out', {str(tmp_path)!r}]))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip().count("\n") == 0 and "pip install -e '.[plot]'" in p.stderr
    assert not any(tmp_path.iterdir())  # nothing ran


@pytest.mark.net
def test_energy_network_quick_equals_the_simulator(tmp_path, rerun_env):
    pytest.importorskip("matplotlib", reason="the figures need matplotlib (pip install -e '.[plot]')")
    rc, out, err = _cli("reproduce", "energy", "--network", "--quick", "--json", "--out", str(tmp_path),
                        env=rerun_env)
    assert rc == 0, err[-2000:]
    d = json.loads(out)
    assert d["problems"] == []
    (row,) = d["experiments"][0]["rows"]
    assert row["network_max_rel_diff"] is not None and row["network_max_rel_diff"] <= 1e-9
    files = d["experiments"][0]["files"]
    mcap = [f for f in files if f.endswith(".mcap")]
    rrd = [f for f in files if f.endswith(".rrd")]
    assert len(mcap) == 1 and len(rrd) == 1 and all(os.path.getsize(f) > 0 for f in mcap + rrd)
    v = subprocess.run([RERUN, "rrd", "verify", rrd[0]], capture_output=True, text=True, timeout=120,
                       env=rerun_env, start_new_session=True)
    assert v.returncode == 0, v.stderr


@pytest.mark.net
def test_demo_summary_puts_both_baseline_readings_beside_the_resilient_run(tmp_path, capsys):
    from nashnet.cli.run import _demo_laws, _print_laws

    sc = nashnet.scenario_from_dict(energy_dict(duration=3.0))
    res = nashnet.run(sc, out_dir=tmp_path, record=False, compare_baseline=True, timeout=120)
    assert res.ok and res.baseline.ok, res.problems
    laws = _demo_laws(sc, res, 1e-6)
    assert [(law["algorithm"], law["where"]) for law in laws] == [
        ("resilient", "network"), ("baseline/hold", "network"), ("baseline/zero", "simulator")]
    zero = nashnet.simulate(sc.with_changes(kind="baseline", on_loss="zero"))
    assert laws[2]["relative_error"] == zero.relative_error and not laws[2]["converged"]
    _print_laws(laws, res.steps)
    out = capsys.readouterr().out
    assert out.count("[network  ]") == 2 and out.count("[simulator]") == 2  # 1 law line + the legend
    assert "did NOT converge" in out
