"""The Python API: the same operations as the CLI, returning result objects whose fields
are the CLI's JSON keys plus the arrays (trajectories, error curves)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .core import scenario as _scenario
from .core import schedule as _sched
from .core.dynamics import SimResult, simulate_arrays
from .core.errors import ScenarioError
from .core.games import UserCodeError
from .core.scenario import Scenario


def load_scenario(path) -> Scenario:
    """Load and validate a scenario file (.toml or .json)."""
    return _scenario.load(path)


def scenario_from_dict(d: dict, name: str | None = None) -> Scenario:
    """Build a scenario in code, with the same structure as the file."""
    return _scenario.from_dict(d if name is None else {**d, "name": name})


def bundled_scenario(name: str = "energy") -> Scenario:
    return _scenario.load(_scenario.bundled(name))


@dataclass
class SimulationResult:
    """``nashnet simulate``: JSON keys plus the arrays."""

    scenario: str
    algorithm: str
    ne: list
    final_estimates: list
    relative_error: float
    time_to_tol: float | None
    steps: int
    tol: float
    denied_pairs: int
    sim: SimResult = field(repr=False)
    diverged_at: int | None = None  # first step whose estimates are not finite
    switching: str = "global"  # when the resilient law switches (the baseline never does)
    baseline: dict = field(default_factory=dict)  # on_loss -> SimulationResult

    # arrays, for notebooks
    @property
    def error(self) -> np.ndarray:
        return self.sim.error

    @property
    def t(self) -> np.ndarray:
        return self.sim.t

    @property
    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """(times, estimates (S, N, n)) decimated."""
        return self.sim.sample_steps * self.sim.h, self.sim.samples

    @property
    def ok(self) -> bool:
        return self.diverged_at is None

    def problems(self) -> list[str]:
        if self.diverged_at is None:
            return []
        return [divergence_message(self.sim.error, self.diverged_at, self.sim.h)]

    def to_dict(self) -> dict:
        d = {"scenario": self.scenario, "algorithm": self.algorithm, "switching": self.switching, "ne": self.ne,
             "final_estimates": self.final_estimates, "relative_error": self.relative_error,
             "time_to_tol": self.time_to_tol, "tol": self.tol, "steps": self.steps,
             "denied_pairs": self.denied_pairs, "diverged_at": self.diverged_at,
             "ok": self.diverged_at is None, "problems": self.problems()}
        if self.baseline:
            d["baseline"] = {k: v.to_dict() for k, v in self.baseline.items()}
        return d


def simulate(scenario: Scenario, tol: float = 1e-6, max_samples: int = 2000, progress=None,
             compare_baseline: bool = False, steps: int | None = None) -> SimulationResult:
    """Reference simulation, in-process. With ``compare_baseline`` (and a resilient
    scenario), the baseline runs under the same schedule with both on_loss readings."""
    x_star = scenario.x_star
    steps = scenario.steps if steps is None else steps
    denied = scenario.denied(steps)
    sim = _simulate(scenario, scenario.law, denied, x_star, tol=tol, max_samples=max_samples, progress=progress)
    res = _wrap(scenario, scenario.law.label, sim)
    if compare_baseline and scenario.law.kind == "resilient":
        for on_loss in ("hold", "zero"):
            b = scenario.with_changes(kind="baseline", on_loss=on_loss)
            bsim = _simulate(b, b.law, denied, x_star, tol=tol, max_samples=max_samples)
            res.baseline[on_loss] = _wrap(b, f"baseline/{on_loss}", bsim)
    return res


def _simulate(sc: Scenario, law, denied, x_star, **kw) -> SimResult:
    """simulate_arrays, with a user gradient that raises turned into one ScenarioError line and
    numpy's overflow warnings silenced: divergence is reported once, as ``diverged_at``."""
    try:
        with np.errstate(over="ignore", invalid="ignore"):
            return simulate_arrays(sc.game, sc.graph, law, denied, sc.X0, x_star, **kw)
    except UserCodeError as exc:
        k = _step_of(exc.__traceback__)
        raise exc.at("simulate" if k is None else f"simulate, step {k}", sc.path) from None
    except Exception as exc:  # noqa: BLE001 - only user code (a python gradient) raises here
        if sc.game.kind != "python":
            raise
        raise ScenarioError("game.gradient", f"{sc.raw['game'].get('gradient')} raised during the "
                                             f"simulation: {exc!r}") from None


# A run has diverged once its relative error exceeds DIVERGE_FACTOR times its start (floored at
# DIVERGE_FLOOR, for a run that starts at the NE), or is not finite. The theorem's bound is
# e(t) <= c e^{-eta t} e(0), with an overshoot c that is a ratio of Lyapunov constants; every
# bundled scenario's largest e(k)/e(0) is 1.06 (cournot; the baselines' 1.0), so a run past
# 10^6 x its start is no convergent run's transient. The networked players apply a per-player
# form of the same test (agents/player.py), the launcher this one to the error curve.
DIVERGE_FACTOR = 1e6
DIVERGE_FLOOR = 1e-9


def divergence_bound(e0: float) -> float:
    """The relative error past which a run that started at ``e0`` has diverged."""
    return DIVERGE_FACTOR * max(float(e0), DIVERGE_FLOOR) if np.isfinite(e0) else 0.0


def _step_of(tb) -> int | None:
    """The step the simulator was at when ``tb`` was raised (its loop variable k)."""
    k = None
    while tb is not None:
        if tb.tb_frame.f_code.co_name == "simulate_arrays":
            v = tb.tb_frame.f_locals.get("k")
            k = v if isinstance(v, int) else k
        tb = tb.tb_next
    return k


def diverged_at(error: np.ndarray) -> int | None:
    """First step whose relative error exceeds ``divergence_bound`` of its start, or is not
    finite (the estimates' norm overflowed, or one of them became NaN)."""
    err = np.asarray(error, float)
    if not len(err):
        return None
    bad = np.flatnonzero(~(err <= divergence_bound(err[0])))
    return int(bad[0]) if len(bad) else None


def divergence_message(error: np.ndarray, k: int, h: float) -> str:
    """``diverged at step k (t = ..): ...`` for the first step ``diverged_at`` names."""
    e = float(np.asarray(error, float)[k])
    how = ("the estimates are no longer finite" if not np.isfinite(e) else
           f"relative error {e:.3g} is more than {DIVERGE_FACTOR:g} x its start ({float(error[0]):.3g})")
    return f"diverged at step {k} (t = {k * h:g}): {how}"


def _wrap(scenario, algorithm, sim: SimResult) -> SimulationResult:
    return SimulationResult(scenario=scenario.name, algorithm=algorithm, ne=sim.x_star.tolist(),
                            final_estimates=sim.final.tolist(), relative_error=float(sim.error[-1]),
                            time_to_tol=sim.time_to_tol, steps=sim.steps, tol=sim.tol,
                            denied_pairs=sim.denied_pairs, sim=sim, diverged_at=diverged_at(sim.error),
                            switching=scenario.law.switching)


def theory(scenario: Scenario, **overrides):
    """The theorem's quantities for the scenario (see nashnet.core.theory)."""
    from .core.theory import theory as _theory

    opts = dict(scenario.theory_opts)
    attack = scenario.raw.get("attack", {})
    opts.setdefault("N0", attack.get("N0", 1.0))
    if "T0" in attack:
        opts.setdefault("T0", attack["T0"])
    opts.update({k: v for k, v in overrides.items() if v is not None})
    try:
        with np.errstate(all="ignore"):
            return _theory(scenario.game, scenario.graph, scenario.schedule, kappa=scenario.law.kappa,
                           attack_gain=scenario.law.attack_gain, switching=scenario.law.switching,
                           kind=scenario.law.kind, **opts)
    except UserCodeError as exc:
        raise exc.at("theory: the NE and the game's constants around it", scenario.path) from None


def schedule(scenario: Scenario, N0: float | None = None, T0: float | None = None) -> dict:
    """The attack schedule and its measured frequency/duration bounds."""
    attack = scenario.raw.get("attack", {})
    N0 = float(attack.get("N0", 1.0) if N0 is None else N0)
    if T0 is None:
        T0 = attack.get("T0")
    if T0 is None:
        durs = [iv.duration for iv in scenario.schedule.intervals]
        T0 = max(durs) if durs else 0.0
    m = _sched.measure(scenario.schedule, N0, float(T0))
    return {"scenario": scenario.name, "intervals": scenario.schedule.to_dict()["intervals"],
            "horizon": scenario.duration, **m.to_dict()}


def run(scenario: Scenario, **options):
    """Networked run: local players, jammer and recorder over Zenoh (see nashnet.runtime.launcher)."""
    from .runtime.launcher import run as _run

    return _run(scenario, **options)
