"""Scenario files and the CLI: bundled scenarios run as they are, every error names the file
and the field, --json prints exactly one object with the documented keys."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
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
    (lambda d: d.setdefault("runtime", {}).update(jammer=False), "runtime.jammer"),  # an attack nobody carries out
    (lambda d: d["algorithm"].update(init_others=[1, 2]), "algorithm.init_others"),
    (lambda d: d.update(game={"kind": "python", "gradient": "no.such.module:f", "players": 5}), "game.gradient"),
])
@pytest.mark.net
def test_bad_scenarios_name_the_field(tmp_path, mutate, field):
    d = energy_dict()
    mutate(d)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    rc, out, err = run_cli("simulate", str(p))
    assert rc == 2 and out == ""
    assert "Traceback" not in err
    assert str(p) in err and field in err


@pytest.mark.net
def test_bad_toml_and_missing_file(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("[game\nkind = 1")
    rc, _, err = run_cli("theory", str(p))
    assert rc == 2 and "not valid TOML" in err and "Traceback" not in err
    rc, _, err = run_cli("schedule", str(tmp_path / "nope.toml"))
    assert rc == 2 and "file not found" in err


@pytest.mark.net
def test_core_is_free_of_io_libraries():
    code = ("import sys, nashnet.core.games, nashnet.core.graph, nashnet.core.schedule, "
            "nashnet.core.dynamics, nashnet.core.theory, nashnet.core.scenario, nashnet.core.wire, "
            "nashnet.core.keys; bad = [m for m in ('zenoh', 'mcap', 'rerun') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr


@pytest.mark.net
def test_the_runtime_and_components_never_import_the_cli():
    """The CLI prints; the launcher, players, jammer and recorder only return results, so no
    import circle cli -> launcher -> cli can come back."""
    code = ("import sys, nashnet.runtime.launcher, nashnet.agents.player, nashnet.attacker.jammer, "
            "nashnet.recorder.process; bad = [m for m in sys.modules if m.startswith('nashnet.cli')]; "
            "print(bad); sys.exit(1 if bad else 0)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr


def test_the_components_sit_at_the_top_level_and_import_as_nashnet():
    """The design card's layout: agents/, attacker/, recorder/ (and display/) beside nashnet/ in
    the repository, one import namespace once installed."""
    import nashnet.agents.player, nashnet.attacker.jammer, nashnet.display.replay, nashnet.recorder.process  # noqa: E401
    root = Path(__file__).resolve().parents[1]
    for mod, folder in ((nashnet.agents.player, "agents"), (nashnet.attacker.jammer, "attacker"),
                        (nashnet.recorder.process, "recorder"), (nashnet.display.replay, "display")):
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


# ------------------------------------------------------------------ every bad input: one line, exit 2

def _cli_error(capsys, *argv):
    """Run the CLI in-process; return (exit code, the one stderr line)."""
    rc = main(list(argv))
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert "Traceback" not in cap.err
    return rc, lines, cap.out


def _write(tmp_path, d, name="bad.json"):
    p = tmp_path / name
    p.write_text(json.dumps(d))
    return p


@pytest.mark.parametrize("mutate, field", [
    (lambda d: d["algorithm"].update(init_others=["15", 10, 5, 0]), "algorithm.init_others"),
    (lambda d: d["algorithm"].update(init_own=[-2, "x", -6, -8, -10]), "algorithm.init_own"),
    (lambda d: d["algorithm"].update(init=[[1] * 5] * 4 + [["a"] * 5]), "algorithm.init"),
    (lambda d: d["graph"].update(weights=["1"] * 6), "graph.weights"),
    (lambda d: d.update(graph={"kind": "random_strong", "seed": "seven"}), "graph.seed"),
    (lambda d: d["attack"].update(seed="one"), "attack.seed"),
    (lambda d: d["algorithm"].update(kappa=10 ** 400), "algorithm.kappa"),
    (lambda d: d["game"].update(b=list(range(1, scn.MAX_PLAYERS + 2))), "game.b"),
    (lambda d: d.update(attack={"kind": "periodic", "period": 1e-9, "duty": 0.5}), "attack.period"),
    (lambda d: d.update(attack={"kind": "periodic", "period": 1e-5, "duty": 0.5}), "attack.period"),
    (lambda d: d["attack"].update(Tf=1e-9), "attack.Tf"),
    (lambda d: d["algorithm"].update(duration=0.001), "algorithm.duration"),
    (lambda d: d["algorithm"].update(duration=1e9), "algorithm.duration"),
    (lambda d: d["game"].update(kind=["energy"]), "game.kind"),
    (lambda d: d.update(game={"kind": "linear", "M": [[1, "2"], [3, 4]], "r": [0, 0]}), "game.M"),
    # an unknown field's name is echoed: escaped and clipped, so the error stays one short line
    (lambda d: d["game"].update({"\n": 1}), "game.'\\n'"),
    (lambda d: d["graph"].update({"w" * 10_000: 1}), "graph.'www"),
])
def test_every_bad_field_is_one_line_and_exit_2(tmp_path, capsys, mutate, field):
    d = energy_dict()
    mutate(d)
    p = _write(tmp_path, d)
    rc, lines, out = _cli_error(capsys, "simulate", str(p))
    assert rc == 2 and out == "" and len(lines) == 1, lines
    assert str(p) in lines[0] and field in lines[0] and len(lines[0]) < 600, lines[0]


def test_nan_and_inf_in_init_are_refused(tmp_path, capsys):
    toml = scn.bundled("energy").read_text().replace("init_own = [-2,", "init_own = [nan,")
    assert "nan" in toml
    p = tmp_path / "nan.toml"
    p.write_text(toml)
    rc, lines, _ = _cli_error(capsys, "simulate", str(p))
    assert rc == 2 and len(lines) == 1 and "algorithm.init_own" in lines[0] and "finite" in lines[0]
    p.write_text(toml.replace("nan,", "inf,"))
    rc, lines, _ = _cli_error(capsys, "theory", str(p))
    assert rc == 2 and "algorithm.init_own" in lines[0]


@pytest.mark.parametrize("content, says", [
    (b"\xff\xfe[game]\nkind = 'energy'\n", "not UTF-8"),
    (b"[" * 100_000 + b"]" * 100_000, "nested too deeply"),
    (b'{"game": {"kind": "energy", "b": [' + b"9" * 5000 + b"]}}", "not valid JSON"),
    (b" " * (scn.MAX_FILE_BYTES + 1), "larger than"),
])
def test_files_that_are_not_scenarios(tmp_path, capsys, content, says):
    p = tmp_path / "bad.json"
    p.write_bytes(content)
    rc, lines, _ = _cli_error(capsys, "schedule", str(p))
    assert rc == 2 and len(lines) == 1 and str(p) in lines[0] and says in lines[0], lines


def test_deep_toml_is_one_line(tmp_path, capsys):
    p = tmp_path / "deep.toml"
    p.write_text("x = " + "[" * 50_000 + "]" * 50_000 + "\n")
    rc, lines, _ = _cli_error(capsys, "theory", str(p))
    assert rc == 2 and len(lines) == 1 and str(p) in lines[0]


GRADIENTS = '''
import math
CALLS = {"n": 0}

def later_raises(i, x):
    CALLS["n"] += 1
    if CALLS["n"] > 50:
        raise ZeroDivisionError("player %d's cost is undefined here" % i)
    return 2 * x[i - 1] - 1.0

def blows_up(i, x):
    return -10.0 * x[i - 1] - 1.0   # a concave "cost": the estimates run off to infinity
'''


def test_a_python_gradient_that_raises_later_is_one_line(tmp_path, capsys, monkeypatch):
    (tmp_path / "usergrad_cli.py").write_text(GRADIENTS)
    monkeypatch.syspath_prepend(str(tmp_path))
    d = energy_dict(duration=2.0, attack=False)
    d["game"] = {"kind": "python", "gradient": "usergrad_cli:later_raises", "players": 5, "x0": [0.5] * 5}
    p = _write(tmp_path, d)
    rc, lines, _ = _cli_error(capsys, "simulate", str(p), "--no-baseline")
    assert rc == 2 and len(lines) == 1 and "game.gradient" in lines[0] and "ZeroDivisionError" in lines[0]


def test_a_diverging_simulation_says_so_and_fails(tmp_path, capsys, monkeypatch):
    """Not a scenario error -- the run is valid and diverges: 'diverged at step k', exit 3."""
    (tmp_path / "usergrad_cli.py").write_text(GRADIENTS)
    monkeypatch.syspath_prepend(str(tmp_path))
    d = energy_dict(duration=20.0, attack=False)  # it diverges within the first 2 s: no longer a run needed
    d["game"] = {"kind": "python", "gradient": "usergrad_cli:blows_up", "players": 5, "x0": [-0.1] * 5}
    sc = nashnet.scenario_from_dict(d)
    res = nashnet.simulate(sc)
    k = res.diverged_at
    assert k is not None and 0 < k <= sc.steps
    bound = 1e6 * res.error[0]  # diverged: past 10^6 x its start, or not finite (nashnet.api.diverged_at)
    assert np.all(res.error[:k] <= bound) and not res.error[k] <= bound
    p = _write(tmp_path, d)
    rc = main(["simulate", str(p), "--no-baseline"])
    out = capsys.readouterr().out
    assert rc == 3 and f"diverged at step {k}" in out
    rc = main(["simulate", str(p), "--no-baseline", "--json"])
    assert rc == 3 and json.loads(capsys.readouterr().out)["diverged_at"] == k


@pytest.mark.net
def test_failures_under_json_are_one_object_and_one_line(tmp_path):
    """A bad scenario and a Zenoh endpoint that cannot resolve: exit 2, one line on stderr
    naming what to fix, no traceback, and with --json exactly one JSON object with ok false."""
    bad = tmp_path / "bad.toml"
    bad.write_text("[game\n")
    rc, out, err = run_cli("simulate", str(bad), "--json")
    assert rc == 2 and "Traceback" not in err and "bad.toml" in err
    obj = json.loads(out)
    assert obj["ok"] is False and "not valid TOML" in obj["problems"][0]
    rc, out, err = run_cli("run", "energy", "--attach", "--run", "r", "--json", "--timeout", "5",
                           "-l", "tcp/nonexistent.invalid:7447")
    assert rc == 2 and "Traceback" not in err and "-l/--listen" in err, err
    assert len(out.splitlines()) == 1 and json.loads(out)["ok"] is False


@pytest.mark.net
def test_a_child_process_fails_like_the_cli(tmp_path):
    """The launcher's children start through nashnet.runtime.child: a bad endpoint there is the
    same one line, exit 2 and (with --json) one object as on the CLI, not a traceback."""
    p = subprocess.run([sys.executable, "-m", "nashnet.runtime.child", "player", "--scenario",
                        str(scn.bundled("energy")), "--run", "r", "--id", "1", "--json",
                        "-l", "tcp/nonexistent.invalid:7447"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr and "-l/--listen" in p.stderr, p.stderr
    assert json.loads(p.stdout)["ok"] is False


@pytest.mark.net
def test_run_without_a_jammer_says_so(tmp_path):
    """`nashnet run` on a scenario with runtime.jammer = false: every edge's estimates delivered
    sender to receiver, and the summary says there was no jammer rather than that it dropped none."""
    p = tmp_path / "direct.json"
    p.write_text(json.dumps(energy_dict(duration=2.0, attack=False, jammer=False)))
    rc, out, err = run_cli("run", str(p), "--out", str(tmp_path / "runs"), "--no-record")
    assert rc == 0, err
    line = next(x for x in out.splitlines() if x.startswith("messages:"))
    assert "(no jammer)" in line and "dropped by the jammer" not in line
    assert "on the 6 edges 1200 = 1200 delivered" in line, line
