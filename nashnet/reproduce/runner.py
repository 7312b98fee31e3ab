"""Runs experiments and writes what they give: the figure (PNG), the table rows (Markdown and
JSON), the loss map's CSV, and with ``network`` the lockstep networked runs' MCAP and .rrd.
This is the edge of the reproduce package: the computation is in ``experiments``."""
from __future__ import annotations

import csv
import json
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

from .. import api
from ..core.jsonable import jsonable
from . import exactmap, figures, metrics, table
from .experiments import EXPERIMENTS, Experiment, lossmap_csv_rows, shared, variant

NETWORK_QUICK_DURATION = 10.0  # s of algorithm time per networked run with --quick
NETWORK_TOL = 1e-9  # networked lockstep = simulator, relative


@dataclass
class Outcome:
    experiment: Experiment
    files: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    seconds: float = 0.0

    def to_dict(self) -> dict:
        return {"name": self.experiment.name, "title": self.experiment.title, "figure": self.experiment.figure,
                "rows": jsonable(self.experiment.rows()), "findings": self.experiment.findings,
                "files": self.files, "problems": self.problems, "seconds": round(self.seconds, 2)}


def check_plot_extra() -> None:
    """Raise MissingPlotExtra before any work if matplotlib is not installed."""
    figures.pyplot()


def network_runs(exp: Experiment, out: Path, quick: bool, log=print) -> tuple[list[str], list[str]]:
    """Each run of the experiment again, lockstep over Zenoh through the jammer, recorded; its
    difference from the simulator on the same scenario goes into the run's row."""
    from ..display.replay import replay

    files, problems = [], []
    for run in exp.runs:
        sc = run.scenario
        if quick and sc.duration > NETWORK_QUICK_DURATION:
            sc = variant(sc, algorithm={"duration": NETWORK_QUICK_DURATION})
        sc = variant(sc, runtime={"mode": "lockstep"})
        sim = api.simulate(sc, tol=1e-6)
        log(f"  network: {exp.name} / {run.label}: {sc.N} players, {sc.steps} steps")
        res = api.run(sc, out_dir=out / "network" / exp.name, record=True, timeout=120 + sc.steps / 20)
        run.network, run.net_sim = res, sim
        run.net_diff = metrics.max_rel_diff(res.error, sim.error, res.final_estimates, sim.final_estimates)
        problems += [f"{exp.name} / {run.label}: {p}" for p in res.problems]
        if run.net_diff > NETWORK_TOL:
            problems.append(f"{exp.name} / {run.label}: networked run differs from the simulator by "
                            f"{run.net_diff:.3g} (relative) > {NETWORK_TOL:g}")
        if res.mcap:
            files.append(res.mcap)
    mcaps = [r.network.mcap for r in exp.runs if r.network is not None and r.network.mcap]
    if mcaps:  # one recording per experiment, its runs overlaid under their own names
        rrd = str(out / "network" / f"{exp.name}.rrd")
        names = [re.sub(r"[^A-Za-z0-9.]+", "-", r.label).strip("-") for r in exp.runs if r.network and r.network.mcap]
        replay(mcaps, save=rrd, spawn=False, names=names)
        for r in exp.runs:
            r.rrd = rrd
        files.append(rrd)
    return files, problems


def run_experiment(name: str, out: Path, network: bool = False, quick: bool = False, log=print) -> Outcome:
    t0 = time.perf_counter()
    exp = EXPERIMENTS[name](quick=quick)
    oc = Outcome(exp)
    if network and exp.runs:
        files, problems = network_runs(exp, out, quick, log)
        oc.files += files
        oc.problems += problems
    elif network:
        exp.findings.append("not run over the network: a sweep of hundreds of schedules (the batched loop "
                            "equals the simulator, which lockstep runs equal)")
    oc.files.append(figures.save_figure(exp, out / f"{name}.png"))
    rows = exp.rows()
    (out / f"{name}.md").write_text(table.markdown(rows))
    (out / f"{name}.json").write_text(json.dumps(jsonable(rows), indent=1) + "\n")
    oc.files += [str(out / f"{name}.md"), str(out / f"{name}.json")]
    if name == "lossmap":
        p = out / "lossmap.csv"
        with p.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["period_s", "duty", "law", "relative_error_at_horizon", "converged_1e-6", "theorem_holds",
                        *exactmap.CSV_COLUMNS])
            for period, duty, law, err, conv, holds, extra in lossmap_csv_rows(exp):
                w.writerow([f"{period:.6g}", f"{duty:.6g}", law, f"{err:.6e}", int(conv), int(holds), *extra])
        oc.files.append(str(p))
    oc.seconds = time.perf_counter() - t0
    return oc


def reproduce(names, out_dir, network: bool = False, quick: bool = False, log=print) -> list[Outcome]:
    """Run the named experiments (in the order of EXPERIMENTS) and write results.md/.json."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    check_plot_extra()
    outcomes = []
    with shared():  # a scenario several experiments run is simulated once
        for name in [n for n in EXPERIMENTS if n in set(names)]:
            log(f"reproduce {name} ...")
            outcomes.append(run_experiment(name, out, network=network, quick=quick, log=log))
    rows = [r for oc in outcomes for r in oc.experiment.rows()]
    (out / "results.md").write_text(table.markdown(rows))
    (out / "results.json").write_text(json.dumps([oc.to_dict() for oc in outcomes], indent=1) + "\n")
    return outcomes
