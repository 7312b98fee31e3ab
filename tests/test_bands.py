"""nashnet simulate --seeds K: every seed's numbers are plain simulate's, the bands are their
quantiles, and the counts add up."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest

import nashnet
from nashnet.reproduce import bands as B
from nashnet.reproduce import metrics
from nashnet.reproduce.experiments import variant

from conftest import energy_dict

K = 4


def _scenario(duration=70.0):
    return nashnet.scenario_from_dict(energy_dict(duration=duration))


@pytest.fixture(scope="module")
def result():
    return B.bands(_scenario(), K)


def test_every_seed_is_plain_simulate_of_that_seed(result):
    sc = _scenario()
    for label, alg in B.LAWS:
        runs = result["laws"][label]["per_seed"]
        assert [r["seed"] for r in runs] == list(range(1, K + 1))
        for r in runs:
            s = variant(sc, algorithm=alg, attack={**sc.raw["attack"], "seed": r["seed"]})
            ref = nashnet.simulate(s, tol=1e-6)
            rate = metrics.decay_rate(ref.t, ref.error)
            assert (r["decay_rate"] is None) == (rate is None)
            if rate is not None:
                assert r["decay_rate"] == pytest.approx(rate, rel=1e-6, abs=1e-9)
            assert r["time_to_tol"] == ref.time_to_tol  # same steps, same first step below tol
            assert r["relative_error"] == pytest.approx(ref.relative_error, rel=1e-9)


def test_bands_are_the_quantiles_and_the_counts_add_up(result):
    for label, v in result["laws"].items():
        runs = v["per_seed"]
        rates = np.array([r["decay_rate"] for r in runs if r["decay_rate"] is not None])
        assert v["fitted"] == len(rates) and v["runs"] == K
        assert v["reached"] + v["not_reached"] == K
        assert v["reached"] == sum(r["time_to_tol"] is not None for r in runs)
        if len(rates):
            b = v["decay_rate"]
            for key, q in B.QUANTILES:
                assert b[key] == pytest.approx(np.percentile(rates, 100 * q), rel=1e-12)
            assert rates.min() <= b["p05"] <= b["median"] <= b["p95"] <= rates.max()
        t = v["time_to_tol"]
        if v["reached"] == K:
            times = [r["time_to_tol"] for r in runs]
            assert t["median"] == pytest.approx(float(np.median(times)))
            assert min(times) <= t["p05"] <= t["p95"] <= max(times)
        elif v["reached"] == 0:
            assert t == {"median": None, "p05": None, "p95": None}
    # the resilient law reaches 1e-6 within 70 s on these bounds; the zero reading never does
    assert result["laws"]["resilient"]["reached"] == K and result["laws"]["baseline/zero"]["reached"] == 0


def test_quantile_with_unreached_runs():
    assert B.quantile([1.0, 2.0, math.inf], 0.5) == 2.0
    assert B.quantile([1.0, 2.0, math.inf], 0.95) == math.inf
    assert B.band([3.0, math.inf, math.inf]) == {"median": None, "p05": None, "p95": None}
    assert B.band([]) is None
    b = B.band([1.0, 2.0, 3.0, math.inf])
    assert b["median"] == 2.5 and b["p05"] == pytest.approx(1.15) and b["p95"] is None


@pytest.mark.net  # runs the CLI as a subprocess
def test_cli_seeds_json_and_errors(tmp_path):
    p = tmp_path / "s.json"
    p.write_text(json.dumps(energy_dict(duration=20.0)))
    run = subprocess.run([sys.executable, "-m", "nashnet", "simulate", str(p), "--seeds", "3", "--json"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    d = json.loads(run.stdout)
    assert d["seeds"] == 3 and set(d["laws"]) == {"resilient", "baseline/hold", "baseline/zero", "pavel"}
    for v in d["laws"].values():
        assert set(v["decay_rate"]) == {"median", "p05", "p95"} and v["reached"] + v["not_reached"] == 3
    for bad in (["--seeds", "0"], ["--seeds", "-2"]):
        run = subprocess.run([sys.executable, "-m", "nashnet", "simulate", str(p), *bad],
                             capture_output=True, text=True, timeout=120)
        assert run.returncode == 2 and "--seeds" in run.stderr and "Traceback" not in run.stderr
    run = subprocess.run([sys.executable, "-m", "nashnet", "simulate", "lossmap", "--seeds", "2"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "attack.kind" in run.stderr and run.stderr.strip().count("\n") == 0
    run = subprocess.run([sys.executable, "-m", "nashnet", "simulate", "nonquadratic", "--seeds", "2"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "game.kind" in run.stderr and run.stderr.strip().count("\n") == 0
