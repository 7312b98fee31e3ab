"""The experiments of the paper's Section V (and the loss map beyond it) as data: which
scenarios run, with which variants, and what the runs gave. Pure computation with the
reference simulator; networked runs, figures and files live in ``runner`` and ``figures``.

Every experiment starts from a bundled scenario file (nashnet/scenarios/*.toml, whose
comments state the settings the paper leaves open) and derives its variants in code."""
from __future__ import annotations

import json
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from .. import api
from ..core import schedule as sched
from ..core.scenario import Scenario, from_dict
from ..core.theory import theory as core_theory
from . import batch, exactmap, figures, metrics

TOL = 1e-6


@dataclass
class Run:
    """One simulated run of an experiment (a curve in its figure, a row in its table)."""

    label: str
    scenario: Scenario
    sim: api.SimulationResult
    theory: object  # nashnet.core.theory.Theory
    network: object = None  # nashnet.runtime.launcher.RunResult, with --network
    net_sim: api.SimulationResult | None = None  # the simulator on the networked run's scenario
    net_diff: float | None = None
    rrd: str | None = None
    band: dict | None = None  # bands.bands' entry for this run's law over K seeds (random schedules)

    @property
    def decay_rate(self) -> float | None:
        return metrics.decay_rate(self.sim.t, self.sim.error)

    def row(self, experiment: str) -> dict:
        th = self.theory
        return {"experiment": experiment, "run": self.label, "ne": [round(v, 4) for v in self.sim.ne],
                "relative_error": self.sim.relative_error, "time_to_1e-6": self.sim.time_to_tol,
                "decay_rate": self.decay_rate, "eta": _finite(th.eta), "kappa_ok": th.kappa_ok,
                "frequency_ok": th.frequency_ok, "duration_ok": th.duration_ok,
                "conditions_hold": th.conditions_hold, "Tf": _finite(th.Tf), "Ta": _finite(th.Ta),
                "N0": th.N0, "T0": th.T0, "network_max_rel_diff": self.net_diff,
                **({"seeds": self.band["runs"], "decay_rate_band": self.band["decay_rate"],
                    "time_to_1e-6_band": self.band["time_to_tol"], "seeds_reached": self.band["reached"]}
                   if self.band else {})}


@dataclass
class Experiment:
    name: str
    title: str
    figure: str  # the paper's figure it stands for
    runs: list[Run]
    findings: list[str] = field(default_factory=list)  # plain sentences for the summary
    data: dict = field(default_factory=dict)  # extra arrays (the loss map's grid)

    def rows(self) -> list[dict]:
        return [r.row(self.name) for r in self.runs] + self.data.get("rows", [])

    def run(self, label: str) -> Run:
        return next(r for r in self.runs if r.label == label)


def _finite(v):
    return float(v) if v is not None and np.isfinite(v) else None


# ------------------------------------------------------------------------- helpers

def variant(sc: Scenario, name: str | None = None, **tables) -> Scenario:
    """A copy of the scenario with some tables' fields replaced (``attack`` replaced whole)."""
    raw = json.loads(json.dumps(sc.raw))
    for tbl, changes in tables.items():
        if tbl == "attack" or tbl == "graph":
            raw[tbl] = dict(changes)
        else:
            raw.setdefault(tbl, {}).update(changes)
    if name:
        raw["name"] = name
    return from_dict(raw, source=sc.path)


_SHARED: dict | None = None  # within shared(): what was computed, by scenario (see there)


@contextmanager
def shared():
    """Within it, a scenario that several experiments run is simulated once, and its K-seed band
    per law computed once: the energy game's own scenario is the resilient run of four
    experiments (energy, comparison, kappa = 10, the paper's digraph), and its band that of three.
    The same scenario gives the same bits, so the tables are those of separate runs.
    ``nashnet reproduce`` runs its experiments in one; outside, nothing is kept."""
    global _SHARED
    outer, _SHARED = _SHARED, ({} if _SHARED is None else _SHARED)
    try:
        yield
    finally:
        _SHARED = outer


def _numbers(v):
    """The raw scenario with every number a float: kappa = 10 and 10.0 are one scenario."""
    if isinstance(v, dict):
        return {k: _numbers(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_numbers(x) for x in v]
    return float(v) if isinstance(v, int) and not isinstance(v, bool) else v


def _key(sc: Scenario) -> str:
    return json.dumps([str(sc.path), _numbers(sc.raw)], sort_keys=True)


def _memo(what: tuple, compute: Callable):
    if _SHARED is None:
        return compute()
    if what not in _SHARED:
        _SHARED[what] = compute()
    return _SHARED[what]


def simulate_run(label: str, sc: Scenario) -> Run:
    """Simulate ``sc`` and evaluate the theorem for its game, graph, kappa and schedule (for a
    baseline too: the conditions then say what the resilient law would be promised)."""
    sim, th = _memo(("run", _key(sc)), lambda: (api.simulate(sc, tol=TOL), api.theory(sc)))
    return Run(label, sc, sim, th)


def law_bands(sc: Scenario, K: int, laws) -> dict:
    """bands.bands(sc, K, laws=laws)["laws"], a law's entry shared within shared() (each law's
    band is computed on its own, so taking it from another call changes nothing)."""
    from . import bands
    key = _key(sc)
    if _SHARED is not None:
        missing = tuple((lb, alg) for lb, alg in laws if ("band", key, K, lb, json.dumps(alg, sort_keys=True))
                        not in _SHARED)
    else:
        missing = tuple(laws)
    got = bands.bands(sc, K, laws=missing)["laws"] if missing else {}
    out = {}
    for lb, alg in laws:
        out[lb] = _memo(("band", key, K, lb, json.dumps(alg, sort_keys=True)), lambda: got[lb])
    return out


def _bundled(name: str) -> Scenario:
    return api.bundled_scenario(name)


def _baselines(sc: Scenario):
    return [("baseline, on_loss = hold", variant(sc, algorithm={"kind": "baseline", "on_loss": "hold"})),
            ("baseline, on_loss = zero", variant(sc, algorithm={"kind": "baseline", "on_loss": "zero"}))]


def _conv(run: Run) -> str:
    t = run.sim.time_to_tol
    return (f"converges (1e-6 at t = {t:.1f} s)" if t is not None
            else f"does not reach 1e-6 (relative error {run.sim.relative_error:.2g} at the horizon)")


SEEDS, SEEDS_QUICK = 100, 10  # Monte-Carlo bands: random schedules (seeds 1..K) within the same bounds
RESILIENT_ONLY = (("resilient", {"kind": "resilient"}),)


def seeds(quick: bool) -> int:
    return SEEDS_QUICK if quick else SEEDS


def add_bands(runs: list[Run], quick: bool) -> None:
    """Each (resilient) run gets the band of its own scenario over K seeds of its random schedule."""
    for r in runs:
        r.band = law_bands(r.scenario, seeds(quick), RESILIENT_ONLY)["resilient"]


def band_text(b: dict | None) -> str:
    """'rate 0.246 [0.241, 0.250] 1/s, 1e-6 at 55.8 [54.9, 57.1] s (K seeds)' from a band entry."""
    if not b:
        return ""
    def q(d, fmt):
        if d is None:
            return "--"
        return " ".join([fmt.format(d["median"]) if d["median"] is not None else "not reached",
                         "[" + ", ".join("not reached" if d[k] is None else fmt.format(d[k])
                                         for k in ("p05", "p95")) + "]"])
    t = ("1e-6 not reached" if b["reached"] == 0 else f"1e-6 at {q(b['time_to_tol'], '{:.1f}')} s")
    return f"{b['runs']} seeds: rate {q(b['decay_rate'], '{:.3f}')} 1/s, {t} ({b['reached']}/{b['runs']} reached)"


# --------------------------------------------------------------------- experiments

def motivating(quick: bool = False) -> Experiment:
    sc = _bundled("motivating")
    runs = [simulate_run("baseline, no attacks",
                         variant(sc, algorithm={"kind": "baseline"}, attack={"kind": "none"}))]
    runs += [simulate_run(lbl, b) for lbl, b in _baselines(sc)]
    runs.append(simulate_run("resilient, attacks", sc))
    f = [f"{r.label}: {_conv(r)}" for r in runs]
    return Experiment("motivating", "Nash-Cournot game: baseline vs resilient under DoS", "Figs. 2-3", runs, f)


def energy(quick: bool = False) -> Experiment:
    sc = _bundled("energy")
    r = simulate_run("resilient, attacks", sc)
    th = r.theory
    f = [f"resilient: {_conv(r)}",
         f"the theorem: kappa = {th.kappa:g} {'>' if th.kappa_ok else '<='} kappa_min = {th.kappa_min:.4g}; "
         f"its conditions {'hold' if th.conditions_hold else 'do not hold'} for this schedule "
         f"(measured Tf = {th.Tf:.3g}, Ta = {th.Ta:.3g} with N0 = {th.N0:g}, T0 = {th.T0:g})"]
    return Experiment("energy", "Energy game under DoS (Section V-A)", "Fig. 6", [r], f)


PAVEL_LABEL = "[Pavel19TAC], its own law"  # unit gain on the graph that exists (docs/reproduce.md)


def comparison(quick: bool = False) -> Experiment:
    sc = _bundled("energy")
    runs = [simulate_run(lbl, b) for lbl, b in _baselines(sc)]
    runs += [simulate_run(PAVEL_LABEL, variant(sc, algorithm={"kind": "pavel"})), simulate_run("resilient", sc)]
    from . import bands
    bd = law_bands(sc, seeds(quick), bands.LAWS)
    for r, key in zip(runs, ("baseline/hold", "baseline/zero", "pavel", "resilient")):
        r.band = bd[key]
    f = [f"{r.label}: {_conv(r)} (seed 1); {band_text(r.band)}" for r in runs]
    res = bd["resilient"]["per_seed"]
    for key, name in (("baseline/hold", "hold"), ("pavel", "the law of [Pavel19TAC]")):
        other = bd[key]["per_seed"]
        faster = sum(a["decay_rate"] is not None and b["decay_rate"] is not None and a["decay_rate"] > b["decay_rate"]
                     for a, b in zip(res, other))
        f.append(f"the resilient law decays faster than {name} on {faster} of {len(res)} seeds")
    return Experiment("comparison", "Resilient vs baseline under the same DoS (Section V-B)", "Fig. 7", runs, f)


def gain(quick: bool = False) -> Experiment:
    sc = _bundled("energy")
    kmin = api.theory(sc).kappa_min
    runs = [simulate_run(lbl, variant(sc, algorithm={"kappa": float(k)}))
            for lbl, k in (("kappa = 1", 1), ("kappa = 5", 5), ("kappa = 10", 10),
                           (f"kappa = kappa_min = {kmin:.1f}", kmin))]
    add_bands(runs, quick)
    f = [f"{r.label}: {_conv(r)}, decay rate {_fmt_rate(r.decay_rate)} (seed 1); {band_text(r.band)}" for r in runs]
    return Experiment("gain", "Controller gain kappa (Section V-C 1)", "Fig. 8", runs, f)


def players_scenario(base: Scenario, N: int) -> Scenario:
    """The players experiment's scenario for N players (see players.toml)."""
    return variant(base, name=f"players-{N}", game={"b": [5 * i + 5 for i in range(1, N + 1)]},
                   algorithm={"init_own": [-2 * i for i in range(1, N + 1)],
                              "init_others": [5 * (N - 2 - m) for m in range(N - 1)]})


def players(quick: bool = False) -> Experiment:
    base = _bundled("players")
    runs = [simulate_run(f"N = {N}", players_scenario(base, N)) for N in (3, 5, 10)]
    add_bands(runs, quick)
    f = [f"{r.label}: {_conv(r)}, decay rate {_fmt_rate(r.decay_rate)} (seed 1); {band_text(r.band)}" for r in runs]
    return Experiment("players", "Number of players on a directed cycle (Section V-C 2)", "Fig. 9", runs, f)


TOPOLOGIES = (("cycle", {"kind": "cycle"}),
              ("paper's digraph", {"edges": [[2, 1], [3, 2], [4, 3], [5, 4], [1, 5], [1, 2]]}),
              ("ring with chords", {"kind": "ring_chords"}),
              ("complete", {"kind": "complete"}))


def topology(quick: bool = False) -> Experiment:
    sc = _bundled("energy")
    runs = []
    for lbl, g in TOPOLOGIES:
        v = variant(sc, graph=g)
        r = simulate_run(lbl, v)
        r.label = f"{lbl}: {len(v.graph.edges)} links, lambda2 = {v.graph.lambda2:.4f}"
        runs.append(r)
    add_bands(runs, quick)
    f = [f"{r.label}: {_conv(r)}, decay rate {_fmt_rate(r.decay_rate)} (seed 1); {band_text(r.band)}" for r in runs]
    return Experiment("topology", "Network topology (Section V-C 3)", "Fig. 10", runs, f)


def attacks(quick: bool = False) -> Experiment:
    runs = [simulate_run("inside the conditions", _bundled("attacks-inside")),
            simulate_run("outside the conditions", _bundled("attacks-outside"))]
    f = [f"{r.label} (Tf = {r.theory.Tf:.3g} {'>' if r.theory.frequency_ok else '<='} Tf_min = {r.theory.Tf_min:.3g}, "
         f"Ta = {r.theory.Ta:.3g} {'>' if r.theory.duration_ok else '<='} Ta_min = {r.theory.Ta_min:.3g}, conditions "
         f"{'hold' if r.theory.conditions_hold else 'fail'}): {_conv(r)}" for r in runs]
    f.append(f"kappa = {runs[0].theory.kappa:g} (the paper's kappa = 10 is below kappa_min = "
             f"{runs[0].theory.kappa_min:.4g}, where no schedule meets the conditions)")
    return Experiment("attacks", "Attack frequency and duration (Section V-C 4)", "Fig. 11", runs, f)


def nonquadratic(quick: bool = False) -> Experiment:
    sc = _bundled("nonquadratic")
    # the file's 200 s end near 1e-5: this game is slow (epsilon < 0 somewhere, see theory)
    sc = variant(sc, algorithm={"duration": 200.0 if quick else 400.0})
    r = simulate_run("resilient, attacks", sc)
    f = ["NE from the printed costs: (" + ", ".join(f"{v:.4f}" for v in r.sim.ne) + ")",
         f"resilient: {_conv(r)}"]
    return Experiment("nonquadratic", "Non-quadratic game, Example 2", "Fig. 12", [r], f)


WORST_BUDGET, WORST_BUDGET_QUICK = 8.0, 0.5  # s of search per scenario and law
WORST_QUICK_HORIZON = 40.0  # s, with --quick


def worst(quick: bool = False) -> Experiment:
    """nashnet worst within a small budget: the slowest decay found per law, on the bundled
    scenario's bounds, against the theorem's guaranteed rate for that schedule where it has one
    (the theorem bounds the squared error by e^(-eta t): eta / 2 for the error itself)."""
    from . import worst as W
    budget = WORST_BUDGET_QUICK if quick else WORST_BUDGET
    rows, f, data = [], [], {"results": []}
    for name in ("energy", "attacks-inside"):
        sc = _bundled(name)
        if quick:  # half the horizon: each candidate schedule costs half as much
            sc = variant(sc, algorithm={"duration": WORST_QUICK_HORIZON})
        for law in ("resilient", "hold"):
            s = W.Search(sc, law, budget)
            res = s.run(0)
            th = core_theory(sc.game, sc.graph, s.build(*s.best[1]), kappa=sc.law.kappa,
                             attack_gain=sc.law.attack_gain, N0=res["bounds"]["N0"], T0=res["bounds"]["T0"],
                             x_star=sc.x_star, switching=sc.law.switching)
            # the theorem is about the resilient law; for hold its eta is only what it would promise that law
            guaranteed = th.eta / 2 if th.conditions_hold and law == "resilient" else None
            res["guaranteed_rate"] = guaranteed
            res["conditions_hold"] = th.conditions_hold
            data["results"].append(res)
            rows.append({"experiment": "worst", "run": f"{name}, {law}", "worst": True,
                         "ne": [round(v, 4) for v in sc.x_star], "decay_rate": res["decay_rate"],
                         "bundled_decay_rate": res["bundled_decay_rate"], "guaranteed_rate": guaranteed,
                         "eta": _finite(th.eta), "kappa_ok": th.kappa_ok, "frequency_ok": th.frequency_ok,
                         "duration_ok": th.duration_ok, "conditions_hold": th.conditions_hold,
                         "Tf": res["Tf"], "Ta": res["Ta"], "N0": res["bounds"]["N0"], "T0": res["bounds"]["T0"],
                         "budget_s": budget, "tried": sum(res["tried"].values()), "attacks": res["attacks"],
                         "relative_error": None, "time_to_1e-6": None, "network_max_rel_diff": None})
            g = (f"the theorem guarantees {guaranteed:.4f} 1/s (eta / 2, eta = {th.eta:.4f}) for it"
                 if guaranteed is not None else "the theorem guarantees no rate (its conditions fail)"
                 if not th.conditions_hold else "the theorem does not cover this law (it is about the resilient one)")
            f.append(f"{name}, {law}: worst decay rate found {_fmt_rate(res['decay_rate'])} "
                     f"({sum(res['tried'].values())} schedules in {budget:g} s; measured Tf = {res['Tf']:.3g}, "
                     f"Ta = {res['Ta']:.4g}), bundled {_fmt_rate(res['bundled_decay_rate'])}; {g}")
    data["rows"] = rows
    return Experiment("worst", "Worst schedule found within the bounds, per law, against the theorem", "beyond the paper",
                      [], f, data)


LAWS = (("resilient", {"kind": "resilient"}),
        ("baseline, on_loss = hold", {"kind": "baseline", "on_loss": "hold"}),
        ("baseline, on_loss = zero", {"kind": "baseline", "on_loss": "zero"}))


def lossmap_grid(quick: bool):
    """Periods (s, log-spaced) and duties of the sweep, and the horizon."""
    if quick:
        return np.geomspace(0.2, 20.0, 7), np.linspace(0.05, 0.95, 7), 40.0
    return np.geomspace(0.1, 20.0, 20), np.linspace(0.05, 0.95, 19), 80.0


def theorem_cell(sc: Scenario, period: float, duty: float):
    """Theorem 1 for one cell of the map. The attack is [m P, m P + duty P) on every channel,
    so N0 = 1 gives Tf = P and T0 = duty (1 - duty) P gives Ta = 1/duty exactly for every
    window, however long the run (both are free constants of Definitions 1-2). A few periods
    of schedule are enough to measure that."""
    s = sched.periodic([tuple(e) for e in sc.edge_index()], period, duty, 0.0, 4 * period)
    return core_theory(sc.game, sc.graph, s, kappa=sc.law.kappa, attack_gain=sc.law.attack_gain,
                       N0=1.0, T0=duty * (1 - duty) * period, x_star=sc.x_star, switching=sc.law.switching)


def lossmap(quick: bool = False) -> Experiment:
    sc = _bundled("lossmap")
    periods, duties, horizon = lossmap_grid(quick)
    periods = exactmap.whole_steps(periods, sc.law.h)  # whole steps: the schedule is exactly periodic
    sc = variant(sc, algorithm={"duration": horizon})
    PP, DD = np.meshgrid(periods, duties)  # rows: duty, columns: period
    masks = batch.periodic_masks(sc.edge_index(), PP.ravel(), DD.ravel(), sc.law.h, sc.steps, sc.duration)
    denied = np.broadcast_to(masks[:, :, None], masks.shape + (len(sc.graph.edges),))
    errors = {}
    laws = [(label, variant(sc, algorithm=alg).law) for label, alg in LAWS]
    with np.errstate(over="ignore", invalid="ignore"):
        for label, law in laws:
            _, err = batch.simulate_batch(sc.game, sc.graph, law, denied, sc.X0, sc.x_star)
            errors[label] = np.where(np.isfinite(err), err, np.inf).reshape(PP.shape)
    ex = exactmap.lossmap_exact(sc, laws, masks, PP.ravel(), PP.shape)
    ths = [theorem_cell(sc, p, d) for p, d in zip(PP.ravel(), DD.ravel())]
    holds = np.array([t.conditions_hold for t in ths]).reshape(PP.shape)
    th = ths[0]
    duty_max = th.lambda_a / (th.lambda_a + th.lambda_b) if th.lambda_a > 0 else 0.0
    rows, f = [], []
    for label, _ in LAWS:
        conv = errors[label] < TOL
        rows.append({"experiment": "lossmap", "run": label, "ne": [round(v, 4) for v in sc.x_star],
                     "relative_error": None,  # one per cell: see the CSV; the worst in the theorem's region:
                     "worst_error_in_theorem_region": float(np.max(errors[label][holds])) if holds.any() else None,
                     "time_to_1e-6": None, "decay_rate": None, "eta": None, "kappa_ok": th.kappa_ok,
                     "frequency_ok": None, "duration_ok": None, "conditions_hold": None,
                     "Tf": None, "Ta": None, "N0": 1.0, "T0": None, "network_max_rel_diff": None,
                     "cells": int(conv.size), "converged_cells": int(conv.sum()),
                     "theorem_cells": int(holds.sum()),
                     "theorem_cells_converged": int((conv & holds).sum()),
                     "rho_below_1_cells": int(ex[label]["converges"].sum())})
        f.append(f"{label}: reaches 1e-6 by t = {horizon:g} s on {int(conv.sum())} of {conv.size} cells "
                 f"({int((conv & holds).sum())} of the {int(holds.sum())} the theorem covers)")
        f.append(exactmap.finding(label, ex[label], ex["cells"]))
    f.append(f"the theorem covers duty < lambda_a/(lambda_a + lambda_b) = {duty_max:.3f} "
             f"(kappa = {sc.law.kappa:g}; the frequency condition is void with mu = 1)")
    f.append(exactmap.degenerate_finding(ex["cells"], PP.ravel(), DD.ravel()))
    return Experiment("lossmap", "Convergence-loss map: periodic all-channel DoS", "beyond the paper", [], f,
                      data={"periods": periods, "duties": duties, "horizon": horizon, "errors": errors,
                            "theorem": holds, "duty_max": duty_max, "kappa": sc.law.kappa, "rows": rows,
                            "exact": ex})


def _fmt_rate(r):
    return "n/a" if r is None else f"{r:.3f} 1/s"


@dataclass(frozen=True)
class ExperimentSpec:
    """One entry of ``nashnet reproduce``: its name, the line ``--list`` prints, the function
    that runs it (pure: the simulator) and the one that draws its figure (``figures.fig_*``,
    matplotlib imported only when called). Calling it runs the experiment."""
    name: str
    description: str
    build: Callable[..., Experiment]
    draw: Callable  # (Experiment, pyplot) -> matplotlib Figure

    def __call__(self, quick: bool = False) -> Experiment:
        return self.build(quick=quick)


def _registry(*specs: ExperimentSpec) -> dict[str, ExperimentSpec]:
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise ValueError(f"experiment names must be unique: {names}")
    return {s.name: s for s in specs}


# Adding an experiment: its function above, its fig_<name> in figures.py, one entry here.
EXPERIMENTS: dict[str, ExperimentSpec] = _registry(
    ExperimentSpec("motivating", "Nash-Cournot game: baseline without/with attacks, resilient with (Figs. 2-3)",
                   motivating, figures.fig_motivating),
    ExperimentSpec("energy", "energy game under DoS: attacks per channel, all estimates, relative error (Fig. 6)",
                   energy, figures.fig_energy),
    ExperimentSpec("comparison", "resilient vs baseline (on_loss = hold and zero) under the same DoS (Fig. 7)",
                   comparison, figures.fig_comparison),
    ExperimentSpec("gain", "kappa = 1, 5, 10 and the theorem's kappa_min (Fig. 8)", gain, figures.fig_gain),
    ExperimentSpec("players", "N = 3, 5, 10 on a directed cycle, b_i = 5 i + 5 (Fig. 9)", players,
                   figures.fig_players),
    ExperimentSpec("topology", "digraphs with fewer and more links, lambda2 in the legend (Fig. 10)", topology,
                   figures.fig_topology),
    ExperimentSpec("attacks", "attacks inside and outside the theorem's conditions, kappa = 200 (Fig. 11)", attacks,
                   figures.fig_attacks),
    ExperimentSpec("nonquadratic", "Example 2, NE from the printed costs (Fig. 12)", nonquadratic,
                   figures.fig_nonquadratic),
    ExperimentSpec("worst", "beyond the paper: the worst schedule found within the bounds, per law, against eta / 2",
                   worst, figures.fig_worst),
    ExperimentSpec("lossmap", "beyond the paper: attack period x duty sweep, all three laws, theorem region", lossmap,
                   figures.fig_lossmap),
)


def lossmap_csv_rows(exp: Experiment):
    """(period, duty, law, final relative error, converged, theorem holds) per cell and law,
    then exactmap.csv_fields' (rho, exact_rate, ...) for the same cell and law."""
    d = exp.data
    for label, err in d["errors"].items():
        for a, duty in enumerate(d["duties"]):
            for b, period in enumerate(d["periods"]):
                e = float(err[a, b])
                yield (float(period), float(duty), label, e, bool(e < TOL), bool(d["theorem"][a, b]),
                       exactmap.csv_fields(d["exact"], label, a, b))
