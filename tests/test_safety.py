"""A run never returns a wrong answer with ok=true (issue 24): finite blow-ups are named, a game
without a unique NE is refused, the report path never blocks, an error line never ends empty,
and a user gradient that fails is one line naming the file, the field and the step."""
import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

import nashnet
from nashnet.cli import main
from nashnet.core.errors import ScenarioError

from conftest import energy_dict

USER = '''
import math
CALLS = [0]

def raises_away(i, x):            # fine at the origin (the load check), raises elsewhere
    if abs(sum(x)) > 1e-9:
        raise ZeroDivisionError("boom at " + str(i))
    return x[i - 1] - 1.0

def nan_later(i, x):              # NE at x_i = i; nan on the way there from below
    v = x[i - 1]
    return float("nan") if 0.5 < v < 0.6 else v - i

def nan_near(i, x):               # the NE solver passes (it lands on x_i = i); theory's samples do not
    v = x[i - 1]
    return float("nan") if 1e-3 < abs(v - i) < 0.5 else v - i

def quadratic(i, x):
    return 2.0 * x[i - 1] + 0.5 * sum(x) - 10.0 * i

def chatty(i, x):
    print("hello from the user's gradient")
    return 2.0 * x[i - 1] + 0.5 * sum(x) - 10.0 * i

print("hello from the user's module")
'''


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    (tmp_path / "usergrad_safety.py").write_text(USER)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PYTHONPATH", str(tmp_path) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    sys.modules.pop("usergrad_safety", None)
    return tmp_path


def _scen(tmp_path, d, name="s.json"):
    p = tmp_path / name
    p.write_text(json.dumps(d))
    return p


def python_game(fn, duration=2.0):
    d = energy_dict(duration=duration, attack=False)
    d["game"] = {"kind": "python", "gradient": f"usergrad_safety:{fn}", "players": 5}
    return d


def one_line(capsys):
    out = capsys.readouterr()
    lines = [ln for ln in out.err.strip().splitlines() if not ln.startswith("hello from")]  # the user's prints
    assert len(lines) == 1 and "Traceback" not in out.err, out.err
    return lines[0], out.out


# ---------------------------------------------------------------- 2. divergence by size

def unstable():
    d = energy_dict(duration=30.0, attack=False)
    d["algorithm"].update(kappa=1000, step=1.0)  # the case: 5.5e12 and ok=true
    return d


def test_a_finite_blow_up_is_diverged_in_simulate(tmp_path, capsys):
    sc = nashnet.scenario_from_dict(unstable())
    res = nashnet.simulate(sc)
    k = res.diverged_at
    assert k is not None and np.all(np.isfinite(res.error[:k + 1]))  # finite, and diverged all the same
    assert res.error[k] > 1e6 * res.error[0] >= res.error[k - 1]
    assert not res.ok and res.to_dict()["ok"] is False
    p = _scen(tmp_path, unstable())
    assert main(["simulate", str(p), "--no-baseline"]) == 3
    assert f"diverged at step {k}" in capsys.readouterr().out
    assert main(["simulate", str(p), "--no-baseline", "--json"]) == 3
    d = json.loads(capsys.readouterr().out)
    assert d["ok"] is False and d["diverged_at"] == k and f"diverged at step {k}" in d["problems"][0]


@pytest.mark.net
def test_a_finite_blow_up_stops_the_networked_run(tmp_path):
    p = _scen(tmp_path, unstable())
    k = nashnet.simulate(nashnet.load_scenario(p)).diverged_at
    r = subprocess.run([sys.executable, "-m", "nashnet", "run", str(p), "--no-record", "--json", "--out",
                        str(tmp_path / "runs"), "--timeout", "60"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 3, r.stderr
    out = json.loads(r.stdout)
    assert out["ok"] is False
    said = out["problems"][0]
    assert "diverged at step" in said and "stalled" not in said
    # a player stops once its own estimate is surely past the bound: a step or two after the
    # simulator's first step past it (the error grows ~300x a step here)
    assert 0 <= int(said.split("diverged at step ")[1].split()[0].rstrip(":")) - k <= 3, (said, k)


@pytest.mark.net
def test_a_stable_run_is_not_called_diverged(tmp_path):
    res = nashnet.run(nashnet.scenario_from_dict(energy_dict(duration=2.0)), out_dir=tmp_path, record=False)
    assert res.ok, res.problems


def test_a_singular_linear_game_is_refused_at_load(tmp_path, capsys):
    d = energy_dict(duration=1.0, attack=False)
    d["game"] = {"kind": "linear", "M": [[1, 2, 0, 0, 0], [2, 4, 0, 0, 0], [0, 0, 1, 0, 0], [0, 0, 0, 1, 0],
                                         [0, 0, 0, 0, 1]], "r": [1, 1, 1, 1, 1]}
    p = _scen(tmp_path, d)
    with pytest.raises(ScenarioError, match="game.M: singular .rank 4 < 5.: the game has no unique Nash"):
        nashnet.load_scenario(p)
    for cmd in ("simulate", "run", "theory"):
        assert main([cmd, str(p)]) == 2
        line, _ = one_line(capsys)
        assert str(p) in line and "game.M: singular" in line


# ---------------------------------------------------------------- 3. the report path never blocks

@pytest.mark.net
def test_reports_over_64_kib_do_not_block_the_run(tmp_path):
    """Timeout detection with a deadline below a hop: nearly every step of every in-edge is
    listed as lost in the player's report, which it prints on stdout; past 64 KiB a pipe nobody
    reads blocked it (a correct run reported as failed after 75 s). Now stdout is a file.
    200 s (20,000 steps): on a loaded machine a player can be so late that some messages are in
    before their deadline; 80 s once made a largest report of 64,297 bytes, just under the case."""
    sc = nashnet.scenario_from_dict(energy_dict(duration=200.0, attack=False, detection="timeout",
                                                deadline_ms=0.01))
    res = nashnet.run(sc, out_dir=tmp_path, record=False, timeout=300)
    assert res.ok, res.problems
    outs = sorted((tmp_path / res.run).glob("player-*.out"))
    assert len(outs) == 5
    big = max(f.stat().st_size for f in outs)
    assert big > 64 * 1024, big  # the case: a report bigger than a pipe's buffer
    json.loads(max(outs, key=lambda f: f.stat().st_size).read_text())  # whole


# ---------------------------------------------------------------- 4. no empty tail

@pytest.mark.net
def test_a_killed_player_is_named_with_how_it_ended(tmp_path):
    """kill -9 of a player mid-run: the error line says so, never `exited with code -9:` and nothing."""
    p = _scen(tmp_path, energy_dict(duration=600.0))
    run_id = f"kill9-{os.getpid()}"
    launcher = subprocess.Popen([sys.executable, "-m", "nashnet", "run", str(p), "--no-record", "--run", run_id,
                                 "--out", str(tmp_path / "runs"), "--timeout", "120"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        victim, deadline = None, time.monotonic() + 60
        while victim is None and time.monotonic() < deadline:
            found = subprocess.run(["pgrep", "-f", "--", f"--run {run_id} .*--id 3 "], capture_output=True,
                                   text=True).stdout.split()
            victim = int(found[0]) if found else None
            time.sleep(0.2)
        assert victim is not None
        time.sleep(1.5)  # mid-run
        os.kill(victim, 9)
        _, err = launcher.communicate(timeout=60)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    line = err.strip().splitlines()[-1]
    assert launcher.returncode == 1
    assert "player/3" in line and not line.rstrip().endswith(":"), line
    if "exited with code -9" in line:
        assert "killed by signal 9 (SIGKILL)" in line, line


# ---------------------------------------------------------------- 5. user code

def test_a_gradient_that_raises_in_the_ne_solver_is_one_line(tmp_path, capsys, user_module):
    p = _scen(tmp_path, python_game("raises_away"))
    for cmd in ("simulate", "theory", "run"):
        assert main([cmd, str(p), "--json"] if cmd != "run" else [cmd, str(p), "--json", "--no-record"]) == 2, cmd
        line, out = one_line(capsys)
        assert str(p) in line and "game.gradient" in line and "ZeroDivisionError" in line, line
        assert "in the NE solver" in line or "theory" in line, line
        assert json.loads(out)["ok"] is False  # stdout: the one JSON object


@pytest.mark.net
def test_a_gradient_that_turns_nan_is_one_line_with_the_step(tmp_path, capsys, user_module):
    p = _scen(tmp_path, python_game("nan_later", duration=3.0))
    assert main(["simulate", str(p), "--no-baseline"]) == 2
    line, _ = one_line(capsys)
    assert str(p) in line and "game.gradient" in line and "returned [nan]" in line and "simulate, step " in line
    k = int(line.split("simulate, step ")[1].split(")")[0])
    assert k > 0
    rc = main(["run", str(p), "--no-record", "--out", str(tmp_path / "runs")])
    line, _ = one_line(capsys)
    assert rc == 1 and str(p) in line and "returned [nan]" in line and "'s step " in line, line
    assert "stalled" not in line


def test_theory_names_a_gradient_that_turns_nan(tmp_path, capsys, user_module):
    p = _scen(tmp_path, python_game("nan_near"))
    rc = main(["theory", str(p)])
    line, _ = one_line(capsys)
    assert rc == 2 and str(p) in line and "game.gradient" in line and "returned [nan]" in line and "theory" in line


def test_a_user_modules_prints_go_to_stderr_under_json(tmp_path, capsys, user_module):
    p = _scen(tmp_path, python_game("chatty", duration=0.5))
    for argv in (["simulate", str(p), "--json", "--no-baseline"], ["theory", str(p), "--json"]):
        assert main(argv) == 0
        out = capsys.readouterr()
        json.loads(out.out)  # exactly one JSON object
        assert "hello from the user's gradient" in out.err


def test_a_bad_theory_alpha_is_named_with_the_file_everywhere(tmp_path, capsys):
    d = energy_dict(duration=1.0)
    d["theory"] = {"alpha": -1}
    p = _scen(tmp_path, d)
    for cmd in ("theory", "simulate", "run"):
        assert main([cmd, str(p)]) == 2
        line, _ = one_line(capsys)
        assert f"{p}: theory.alpha: expected a positive number" in line, line


@pytest.mark.net
def test_an_ne_solver_failure_exits_3_from_simulate_and_run_without_warnings(tmp_path):
    d = energy_dict(duration=1.0, attack=False)
    # a python game whose F never vanishes (exp(x_i) + 1 > 0): the NE solver cannot converge
    (tmp_path / "usergrad_nosol.py").write_text("import math\ndef f(i, x):\n    return math.exp(min(x[i - 1], 700.0)) + 1.0\n")
    d["game"] = {"kind": "python", "gradient": "usergrad_nosol:f", "players": 5}
    p = _scen(tmp_path, d)
    env = {**os.environ, "PYTHONPATH": str(tmp_path) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    codes = {}
    for cmd in ("simulate", "run"):
        r = subprocess.run([sys.executable, "-m", "nashnet", cmd, str(p), "--no-record" if cmd == "run" else
                            "--no-baseline"], capture_output=True, text=True, timeout=120, env=env)
        codes[cmd] = r.returncode
        assert "RuntimeWarning" not in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert "NE solver did not converge" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert codes == {"simulate": 3, "run": 3}


def test_a_linear_game_concave_in_a_players_own_action_is_refused(tmp_path):
    d = energy_dict(duration=1.0, attack=False)
    d["game"] = {"kind": "linear", "M": np.diag([2.0, -1.0, 2.0, 2.0, 2.0]).tolist(), "r": [1, 1, 1, 1, 1]}
    with pytest.raises(ScenarioError, match="player 2's own block has eigenvalue -1 <= 0"):
        nashnet.load_scenario(_scen(tmp_path, d))


# ---------------------------------------------------------------- 5. a port taken between pick and bind

@pytest.mark.net
def test_a_listener_port_taken_before_the_child_binds_it_restarts_the_run_on_fresh_ports(tmp_path, monkeypatch):
    """The launcher picks its children's listener ports free, releases them, and each child binds
    its own a moment later; another process (a second run beside this one) can take one between.
    Here every child port of the first pick is held by the test: a child fails with "Address
    already in use" before the start, and the run is started again on fresh ports and succeeds."""
    import socket

    from nashnet.runtime import zconf

    real, calls, held = zconf.free_ports, [], []

    def pick(n):
        ports = real(n)
        calls.append(ports)
        if len(calls) == 1:
            for p in ports[1:]:  # ports[0] is the launcher's own; the rest its children's
                s = socket.socket()
                s.bind(("127.0.0.1", p))
                s.listen()
                held.append(s)
        return ports

    monkeypatch.setattr(zconf, "free_ports", pick)
    try:
        sc = nashnet.scenario_from_dict(energy_dict(duration=0.5, attack=False))
        res = nashnet.run(sc, out_dir=tmp_path, record=False, timeout=120)
    finally:
        for s in held:
            s.close()
    assert len(calls) == 2 and set(calls[0][1:]).isdisjoint(calls[1]), calls
    assert res.ok, res.problems
