"""nashnet worst: the schedule it returns satisfies the bounds (measured independently), its
decay rate is what plain simulate gives on it, and it is never faster than the bundled one."""
import json
import subprocess
import sys

import pytest

import nashnet
from nashnet.core import schedule as sched
from nashnet.reproduce import metrics
from nashnet.reproduce import worst as W

from conftest import energy_dict


def batches(n_random: int, n_local: int):
    """Search.left() counting batches instead of seconds (budget 1): n_random batches of random
    schedules, then n_local of local moves. Every phase runs, and the same work on any machine:
    a wall-clock budget on a loaded one may end the search before the random phase."""
    left = iter([1.0] * n_random + [0.5] * (n_local + 1) + [0.0])
    return lambda self: next(left)


@pytest.mark.parametrize("law", ["resilient", "hold"])
def test_worst_schedule_is_within_the_bounds_and_slower_than_the_bundled_one(law, monkeypatch):
    d = energy_dict(duration=25.0)
    sc = nashnet.scenario_from_dict(d)
    monkeypatch.setattr(W.Search, "left", batches(1, 1))
    res = W.worst(sc, law, budget=1.0)
    assert res["tried"]["random"] > 0 and res["tried"]["local"] > 0  # the search's every phase ran
    a = d["attack"]
    s = sched.Schedule.from_intervals(res["intervals"], sc.edge_index(), sc.duration)
    m = sched.measure(s, a["N0"], a["T0"])
    assert res["bounds_ok"] and m.Tf >= a["Tf"] and m.Ta >= a["Ta"]
    assert m.Tf == pytest.approx(res["Tf"]) and m.Ta == pytest.approx(res["Ta"])
    assert res["decay_rate"] <= res["bundled_decay_rate"]
    assert sum(res["tried"].values()) > 20
    # the reported rate is plain simulate's on that schedule, for that law
    d2 = {**d, "attack": {"kind": "intervals", "intervals": res["intervals"]}}
    d2["algorithm"] = {**d["algorithm"], **W.LAWS[law]}
    ref = nashnet.simulate(nashnet.scenario_from_dict(d2))
    assert metrics.decay_rate(ref.t, ref.error) == pytest.approx(res["decay_rate"], rel=1e-6)
    bundled = nashnet.simulate(nashnet.scenario_from_dict({**d, "algorithm": d2["algorithm"]}))
    assert metrics.decay_rate(bundled.t, bundled.error) == pytest.approx(res["bundled_decay_rate"], rel=1e-6)


@pytest.mark.net  # runs the CLI as a subprocess
def test_cli_worst_json_and_errors(tmp_path):
    p = tmp_path / "s.json"
    p.write_text(json.dumps(energy_dict(duration=15.0)))
    run = subprocess.run([sys.executable, "-m", "nashnet", "worst", str(p), "--law", "hold", "--budget", "2",
                          "--json"], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    assert out["law"] == "hold" and out["bounds_ok"] and out["intervals"]
    for k in ("decay_rate", "bundled_decay_rate", "Tf", "Ta", "tried", "method", "budget_s"):
        assert k in out
    run = subprocess.run([sys.executable, "-m", "nashnet", "worst", "lossmap"], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 2 and "attack.kind" in run.stderr and run.stderr.strip().count("\n") == 0
    run = subprocess.run([sys.executable, "-m", "nashnet", "worst", "nonquadratic"], capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 2 and "game.kind" in run.stderr and "Traceback" not in run.stderr
    run = subprocess.run([sys.executable, "-m", "nashnet", "worst", str(p), "--budget", "0"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "--budget" in run.stderr
