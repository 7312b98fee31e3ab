"""Scenario files and the CLI: bundled scenarios run as they are, every error names the file
and the field, --json prints exactly one object with the documented keys."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

import nashnet
from nashnet.cli import main
from nashnet.core import scenario as scn

from conftest import energy_dict


def run_cli(*args):
    p = subprocess.run([sys.executable, "-m", "nashnet", *args], capture_output=True, text=True, timeout=120)
    return p.returncode, p.stdout, p.stderr


@pytest.mark.parametrize("name", ["energy", "cournot", "nonquadratic"])
def test_bundled_scenarios_load_and_solve(name):
    sc = nashnet.load_scenario(scn.bundled(name))
    assert sc.steps > 0 and sc.x_star.shape == (sc.game.n,)
    assert abs(sc.game.F(sc.x_star)).max() < 1e-10


def test_simulate_json_has_the_contract_keys(capsys):
    assert main(["simulate", "energy", "--json"]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1
    d = json.loads(out)
    for k in ("ne", "final_estimates", "relative_error", "time_to_tol", "steps"):
        assert k in d
    assert d["relative_error"] < 1e-6 and d["time_to_tol"] is not None
    assert len(d["final_estimates"]) == 5 and all(len(r) == 5 for r in d["final_estimates"])
    assert set(d["baseline"]) == {"hold", "zero"}


def test_theory_json_has_the_contract_keys(capsys):
    assert main(["theory", "energy", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    for k in ("epsilon", "iota", "lambda2", "kappa_min", "kappa_ok", "lambda_a", "lambda_b", "mu",
              "Tf_min", "Ta_min", "eta"):
        assert k in d
    assert d["kappa_ok"] is (10 > d["kappa_min"])


def test_theory_human_output_says_which_condition_fails(capsys):
    assert main(["theory", "energy"]) == 0
    out = capsys.readouterr().out
    assert "kappa_min" in out and "sufficient" in out


def test_schedule_json_and_measured_bounds(capsys):
    assert main(["schedule", "energy", "--json", "--n0", "1", "--t0", "0.5"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["intervals"] and {"edge", "start", "duration"} <= set(d["intervals"][0])
    # the generator's bounds hold, as measured
    assert d["Tf"] >= 2.0 - 1e-9 and d["Ta"] >= 3.0 - 1e-9


@pytest.mark.parametrize("mutate, field", [
    (lambda d: d["game"].update(kind="quadratic"), "game.kind"),
    (lambda d: d["game"].update(b=[1, 2]), "game.a"),
    (lambda d: d["algorithm"].update(kappa=-1), "algorithm.kappa"),
    (lambda d: d["algorithm"].update(kapa=3), "algorithm.kapa"),
    (lambda d: d["graph"].update(edges=[[1, 2], [2, 1], [3, 4], [4, 3], [5, 1], [1, 5]]), "graph.edges"),
    (lambda d: d["attack"].update(Ta=0.5), "attack.Ta"),
    (lambda d: d.setdefault("runtime", {}).update(mode="async"), "runtime.mode"),
    (lambda d: d["algorithm"].update(init_others=[1, 2]), "algorithm.init_others"),
    (lambda d: d.update(game={"kind": "python", "gradient": "no.such.module:f", "players": 5}), "game.gradient"),
])
def test_bad_scenarios_name_the_field(tmp_path, mutate, field):
    d = energy_dict()
    mutate(d)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    rc, out, err = run_cli("simulate", str(p))
    assert rc == 2 and out == ""
    assert "Traceback" not in err
    assert str(p) in err and field in err


def test_bad_toml_and_missing_file(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("[game\nkind = 1")
    rc, _, err = run_cli("theory", str(p))
    assert rc == 2 and "not valid TOML" in err and "Traceback" not in err
    rc, _, err = run_cli("schedule", str(tmp_path / "nope.toml"))
    assert rc == 2 and "file not found" in err


def test_core_is_free_of_io_libraries():
    code = ("import sys, nashnet.core.games, nashnet.core.graph, nashnet.core.schedule, "
            "nashnet.core.dynamics, nashnet.core.theory, nashnet.core.scenario, nashnet.core.wire, "
            "nashnet.core.keys; bad = [m for m in ('zenoh', 'mcap', 'rerun') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr


def test_the_runtime_and_components_never_import_the_cli():
    """The CLI prints; the launcher, players, jammer and recorder only return results, so no
    import circle cli -> launcher -> cli can come back."""
    code = ("import sys, nashnet.runtime.launcher, nashnet.agents.player, nashnet.attacker.jammer, "
            "nashnet.recorder.process; bad = [m for m in sys.modules if m.startswith('nashnet.cli')]; "
            "print(bad); sys.exit(1 if bad else 0)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr


def test_the_components_sit_at_the_top_level_and_import_as_nashnet():
    """The design card's layout: agents/, attacker/, recorder/ beside nashnet/ in the repository,
    one import namespace once installed."""
    import nashnet.agents.player, nashnet.attacker.jammer, nashnet.recorder.replay  # noqa: E401
    root = Path(__file__).resolve().parents[1]
    for mod, folder in ((nashnet.agents.player, "agents"), (nashnet.attacker.jammer, "attacker"),
                        (nashnet.recorder.replay, "recorder")):
        name = Path(mod.__file__).name
        assert (root / folder / name).is_file() and not (root / "nashnet" / folder).exists()
        assert Path(mod.__file__).parent.name == folder  # installed under the same folder name


def test_scenario_digest_is_its_content_not_its_file(tmp_path):
    """What `nashnet run --attach` compares: the same scenario as TOML or as the launcher's
    JSON copy has one digest; any change of content (here the attack seed) another."""
    toml_sc = scn.load(scn.bundled("energy"))
    (tmp_path / "copy.json").write_text(toml_sc.to_json())
    assert scn.load(tmp_path / "copy.json").digest() == toml_sc.digest()
    raw = json.loads(toml_sc.to_json())
    raw["attack"]["seed"] = raw["attack"]["seed"] + 1
    assert scn.from_dict(raw).digest() != toml_sc.digest()


@pytest.mark.parametrize("argv, says", [
    (["--attach"], "--attach needs --run RUN"),
    (["--attach", "--run", "r", "--port", "7447"], "--port does nothing with --attach: listen with -l/--listen"),
    (["--attach", "--run", "r", "--baseline"], "--baseline does nothing with --attach"),
])
def test_run_attach_flags_that_cannot_work_are_errors(argv, says, capsys):
    assert main(["run", "energy", *argv]) == 2
    assert says in capsys.readouterr().err
