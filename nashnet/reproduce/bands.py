"""Monte-Carlo bands: K random schedules within the scenario's attack bounds (N0, Tf, T0, Ta;
seeds 1..K), every law, and per law the spread of the decay rate and of the time to the
tolerance over the K schedules. The K schedules run as one batch (simulate_batch, which equals
nashnet.simulate to 1e-12); the numbers are reproduce's own (metrics.decay_rate, time_to).
Pure computation; the CLI prints."""
from __future__ import annotations

import math

import numpy as np

from ..core.errors import ScenarioError
from ..core.scenario import Scenario
from . import batch, metrics
from .experiments import variant

LAWS = (("resilient", {"kind": "resilient"}),
        ("baseline/hold", {"kind": "baseline", "on_loss": "hold"}),
        ("baseline/zero", {"kind": "baseline", "on_loss": "zero"}),
        ("pavel", {"kind": "pavel"}))  # [Pavel19TAC]'s own law (nashnet.core.dynamics)
QUANTILES = (("median", 0.5), ("p05", 0.05), ("p95", 0.95))
MAX_SEEDS = 100_000


def quantile(sorted_vals: list[float], q: float) -> float:
    """Linear-interpolation quantile (numpy's default) of sorted values that may end in +inf: a
    quantile that reaches into the infinite ones is inf (not nan)."""
    n = len(sorted_vals)
    pos = q * (n - 1)
    lo, hi = math.floor(pos), math.ceil(pos)
    a, b = sorted_vals[lo], sorted_vals[hi]
    if hi == lo or a == b:
        return a
    if math.isinf(b):
        return math.inf
    return a + (b - a) * (pos - lo)


def band(values) -> dict | None:
    """{median, p05, p95} of the values (None: no value; an infinite quantile is None too)."""
    v = sorted(values)
    if not v:
        return None
    return {k: (None if math.isinf(x := quantile(v, q)) else float(x)) for k, q in QUANTILES}


def check_batchable(sc: Scenario, what: str) -> None:
    """A one-line error for a game the batched simulator cannot run (a python gradient)."""
    try:
        batch.batched_partials(sc.game)
    except ValueError:
        raise ScenarioError("game.kind", f"{what} runs the batched simulator, which supports energy, cournot "
                                         f"and linear games, not {sc.game.kind!r}") from None


def seed_scenarios(sc: Scenario, K: int) -> list[Scenario]:
    """The scenario with attack.seed = 1..K (everything else as it is)."""
    check_batchable(sc, "--seeds")
    attack = dict(sc.raw.get("attack", {}))
    if attack.get("kind") != "random":
        raise ScenarioError("attack.kind", f"--seeds needs a random schedule (attack.kind = \"random\", whose bounds "
                                           f"N0, Tf, T0, Ta the seeds share); this scenario's is "
                                           f"{attack.get('kind', 'none')!r}")
    if isinstance(K, bool) or not isinstance(K, int) or not 1 <= K <= MAX_SEEDS:
        raise ScenarioError("--seeds", f"expected a whole number of schedules in 1..{MAX_SEEDS}, got {K!r}")
    return [variant(sc, attack={**attack, "seed": s}) for s in range(1, K + 1)]


def bands(sc: Scenario, K: int, tol: float = 1e-6, chunk: int = 50, laws=LAWS) -> dict:
    """Every law (of ``laws``, default all four) on seeds 1..K of the scenario's random schedule;
    per law the bands and each seed's own numbers. The resilient law keeps the scenario's switching."""
    if not (isinstance(tol, (int, float)) and math.isfinite(tol) and tol > 0):
        raise ScenarioError("--tol", f"expected a positive number, got {tol!r}")
    scs = seed_scenarios(sc, K)
    steps = sc.steps
    t = np.arange(steps + 1) * sc.law.h
    masks = [s.denied() for s in scs]
    attack = sc.raw["attack"]
    out = {"scenario": sc.name, "seeds": K, "seed_range": [1, K], "tol": tol, "horizon": sc.duration,
           "steps": steps, "switching": sc.law.switching,
           "bounds": {k: attack.get(k) for k in ("N0", "Tf", "T0", "Ta")},
           "method": "K random schedules (nashnet.core.schedule.random, seeds 1..K) within the scenario's "
                     "N0, Tf, T0, Ta; decay rate: least squares on ln(error) from a tenth of its start to "
                     "1e-12 (reproduce's fit); quantiles: linear interpolation, an unreached tolerance as +inf",
           "laws": {}}
    for label, alg in laws:
        law = variant(sc, algorithm=alg).law
        per_seed = []
        for c0 in range(0, K, chunk):  # a chunk at a time: (chunk, steps + 1) error curves in memory
            den = np.stack(masks[c0:c0 + chunk])
            with np.errstate(over="ignore", invalid="ignore"):
                _, err = batch.simulate_batch(sc.game, sc.graph, law, den, sc.X0, sc.x_star, curve=True)
            for b in range(len(den)):
                e = err[b]
                fin = float(e[-1])
                per_seed.append({"seed": c0 + b + 1, "decay_rate": metrics.decay_rate(t, e),
                                 "time_to_tol": metrics.time_to(t, e, tol),
                                 "relative_error": fin if math.isfinite(fin) else None})
        rates = [r["decay_rate"] for r in per_seed if r["decay_rate"] is not None]
        times = [math.inf if r["time_to_tol"] is None else r["time_to_tol"] for r in per_seed]
        reached = sum(r["time_to_tol"] is not None for r in per_seed)
        out["laws"][label] = {"decay_rate": band(rates), "time_to_tol": band(times), "reached": reached,
                              "not_reached": K - reached, "fitted": len(rates), "runs": K,
                              "per_seed": per_seed}
    return out
