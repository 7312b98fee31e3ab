"""The worst schedule within a scenario's attack bounds: a search over the attack schedules that
satisfy Definitions 1 and 2 with the scenario's N0, Tf, T0, Ta (on its attacked edges) for the
one under which a law's error decays slowest (reproduce's fitted decay rate over the scenario's
horizon). Pure computation; the CLI prints.

The bounds constrain only the network-level attack sequence (the union over edges); which
edges each attack denies is free. The search, within a wall-clock budget:

1. periodic families: network attacks [m P, m P + d) for periods P from Tf up, d the longest
   the duration bound allows for that P (bisection on the core's tightest_Ta) and fractions of
   it, each denying all attacked edges, or one of them, on every attack;
2. random schedules: nashnet.core.schedule.random with attacks as long and as close as the
   bounds allow, random edge subsets per attack, and the best subset of step 1 on every attack;
3. local moves on the best so far, while the budget lasts: one attack's edge subset changed,
   one attack shifted or lengthened, all attacks' edges set to one subset; kept when feasible
   and slower.

Every candidate is checked with schedule.tightest_Tf / tightest_Ta before it is simulated;
candidates are simulated in batches (simulate_batch, equal to nashnet.simulate to 1e-12)."""
from __future__ import annotations

import math
import time

import numpy as np

from ..core import behaviour as behave
from ..core import schedule as sched
from ..core.errors import ScenarioError
from ..core.scenario import Scenario
from . import batch, metrics
from .bands import check_batchable
from .experiments import variant

LAWS = {"resilient": {"kind": "resilient"}, "hold": {"kind": "baseline", "on_loss": "hold"},
        "zero": {"kind": "baseline", "on_loss": "zero"}, "pavel": {"kind": "pavel"}}
SAFETY = 1 - 1e-7  # generated durations/gaps keep this relative margin inside the bounds


class Search:
    def __init__(self, sc: Scenario, law: str, budget: float, chunk: int = 40):
        attack = sc.raw.get("attack", {})
        if attack.get("kind") != "random":
            raise ScenarioError("attack.kind", "worst needs the bounds of a random schedule (attack.kind = "
                                               f"\"random\" with N0, Tf, T0, Ta); this scenario's is "
                                               f"{attack.get('kind', 'none')!r}")
        check_batchable(sc, "worst")
        if law not in LAWS:
            raise ScenarioError("--law", f"unknown {law!r}; allowed: {', '.join(LAWS)}")
        if not (isinstance(budget, (int, float)) and math.isfinite(budget) and budget > 0):
            raise ScenarioError("--budget", f"expected a positive number of seconds, got {budget!r}")
        self.sc = variant(sc, algorithm=LAWS[law])
        self.law_name = law
        self.N0, self.Tf, self.T0, self.Ta = (float(attack[k]) for k in ("N0", "Tf", "T0", "Ta"))
        self.edges = sc.edge_index()
        self.attacked = sched._subset(attack.get("edges"), tuple(self.edges))
        self.horizon, self.h, self.steps = sc.duration, sc.law.h, sc.steps
        self.t = np.arange(self.steps + 1) * self.h
        self.budget, self.chunk = float(budget), chunk
        self.cap = self.T0 * self.Ta / (self.Ta - 1)  # the longest single attack Definition 2 allows
        self.tried = {"bundled": 0, "periodic": 0, "random": 0, "local": 0, "infeasible": 0}
        self.best = None  # (rate, schedule)
        self.t0 = time.perf_counter()

    # ---------------------------------------------------------------- schedules
    def feasible(self, starts, durs) -> bool:
        spans = list(zip(starts, durs))
        if not spans:
            return True
        return (sched.tightest_Tf(spans, self.N0) >= self.Tf and sched.tightest_Ta(spans, self.T0) >= self.Ta)

    def build(self, starts, durs, subsets) -> sched.Schedule:
        ivs = [sched.Interval(e, float(s), float(min(d, self.horizon - s)))
               for s, d, sub in zip(starts, durs, subsets) for e in sub if s < self.horizon]
        return sched.Schedule(tuple(ivs), tuple(self.edges), self.horizon)

    @staticmethod
    def decompose(s: sched.Schedule):
        """(network attack starts, durations, the edges each attack denies) of a schedule whose
        intervals start with the network attack they belong to (as random() makes them)."""
        net = sched.network_intervals(s)
        subs = [sorted({iv.edge for iv in s.intervals if a <= iv.start < a + b}) for a, b in net]
        return [a for a, _ in net], [b for _, b in net], subs

    def periodic(self, P: float, d: float):
        n = int(math.ceil(self.horizon / P))
        starts = [m * P for m in range(n) if m * P < self.horizon]
        return starts, [d] * len(starts)

    def longest_d(self, P: float) -> float:
        """The longest on-time d (< P) a periodic sequence of period P may have (bisection)."""
        lo, hi = 0.0, min(self.cap, P) * SAFETY
        if self.feasible(*self.periodic(P, hi)):
            return hi
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if self.feasible(*self.periodic(P, mid)) else (lo, mid)
        return lo * SAFETY

    # ---------------------------------------------------------------- evaluation
    def rates(self, schedules) -> list[float | None]:
        out = []
        for c in range(0, len(schedules), self.chunk):
            part = schedules[c:c + self.chunk]
            # what the scenario's attack behaviour drops under each schedule (the jammer's decision)
            den = np.stack([behave.denied_mask(s, self.sc.behaviour, self.h, self.steps, self.edges) for s in part])
            with np.errstate(over="ignore", invalid="ignore"):
                _, err = batch.simulate_batch(self.sc.game, self.sc.graph, self.sc.law, den, self.sc.X0,
                                              self.sc.x_star, curve=True)
            out += [metrics.decay_rate(self.t, e) for e in err]
        return out

    def offer(self, kind: str, cands) -> None:
        """cands: (starts, durs, subsets); the feasible ones simulated, the slowest kept."""
        ok = []
        for starts, durs, subs in cands:
            if self.feasible(starts, durs):
                ok.append((starts, durs, subs))
            else:
                self.tried["infeasible"] += 1
        if not ok:
            return
        rs = self.rates([self.build(*c) for c in ok])
        self.tried[kind] += len(ok)
        for r, c in zip(rs, ok):
            key = -math.inf if r is None else r  # no fit: it did not decay at all, the worst there is
            if self.best is None or key < self.best[0]:
                self.best = (key, c)

    def left(self) -> float:
        return self.budget - (time.perf_counter() - self.t0)

    # ---------------------------------------------------------------- the search
    def run(self, seed: int = 0) -> dict:
        rng = np.random.default_rng(seed)
        full = list(self.attacked)
        singles = [[e] for e in self.attacked]
        # 0. the scenario's own schedule: the worst found is never faster than it
        self.offer("bundled", [self.decompose(self.sc.schedule)])
        # 1. periodic families
        Ps = np.unique(np.r_[self.Tf * np.geomspace(1.0, 6.0, 8), self.cap * np.array([1.5, 2.0, 3.0])])
        Ps = Ps[Ps >= self.Tf * (1 - 1e-12)] if self.N0 < 2 else Ps
        cands = []
        for P in Ps:
            dmax = self.longest_d(float(P))
            if dmax <= 0:
                continue
            for frac in (1.0, 0.5):
                starts, durs = self.periodic(float(P), dmax * frac)
                for sub in [full] + (singles if frac == 1.0 else []):
                    cands.append((starts, durs, [sub] * len(starts)))
        self.offer("periodic", cands)
        best_sub = self.best[1][2][0] if self.best else full
        # 2. random schedules within the bounds, as dense as they allow
        k = 0
        while self.left() > 0.6 * self.budget and k < 400:
            batch_c = []
            for _ in range(self.chunk):
                k += 1
                s = sched.random(self.edges, int(rng.integers(2 ** 31)), self.N0, self.Tf, self.T0, self.Ta,
                                 self.horizon, attacked=self.attacked, min_duration=self.cap * rng.uniform(0.3, 1.0),
                                 min_gap=1e-3, mean_gap=float(rng.choice([0.0, 0.05 * self.Tf, 0.25 * self.Tf])))
                starts, durs, subs = self.decompose(s)
                batch_c.append((starts, durs, subs))
                batch_c.append((starts, durs, [best_sub] * len(starts)))
            self.offer("random", batch_c)
        # 3. local moves on the best
        while self.left() > 0 and self.best is not None:
            starts, durs, subs = self.best[1]
            cands = []
            for _ in range(self.chunk):
                st, du, sb = list(starts), list(durs), list(subs)
                move = rng.integers(4)
                i = int(rng.integers(len(st))) if st else 0
                if not st:
                    break
                if move == 0:  # another edge subset for one attack
                    m = int(rng.integers(1, len(full) + 1))
                    sb[i] = sorted(tuple(e) for e in rng.permutation(np.array(full))[:m].tolist())
                elif move == 1:  # shift one attack
                    st[i] = max(0.0, st[i] + rng.normal(0, 0.1 * self.Tf))
                    order = np.argsort(st)
                    st, du, sb = [st[j] for j in order], [du[j] for j in order], [sb[j] for j in order]
                elif move == 2:  # lengthen one attack
                    du[i] = min(self.cap, du[i] * rng.uniform(1.0, 1.3))
                else:  # one subset on every attack
                    sb = [sb[i]] * len(st)
                sb = [[tuple(e) for e in x] for x in sb]
                if any(st[j] + du[j] > st[j + 1] for j in range(len(st) - 1)):
                    continue  # overlapping attacks would merge: not the sequence that was checked
                cands.append((st, du, sb))
            self.offer("local", cands)
        return self.result()

    def result(self) -> dict:
        rate, (starts, durs, subs) = self.best
        s = self.build(starts, durs, subs)
        m = sched.measure(s, self.N0, self.T0)
        bundled = self.rates([self.sc.schedule])[0]  # as given (the decomposed copy is what step 0 tried)
        return {"scenario": self.sc.name, "law": self.law_name, "switching": self.sc.law.switching,
                "bounds": {"N0": self.N0, "Tf": self.Tf, "T0": self.T0, "Ta": self.Ta},
                "decay_rate": None if rate == -math.inf else rate, "bundled_decay_rate": bundled,
                "Tf": m.Tf, "Ta": m.Ta, "bounds_ok": bool(m.Tf >= self.Tf and m.Ta >= self.Ta),
                "attacks": m.network.attacks, "attacked_time": m.network.attacked_time,
                "intervals": s.to_dict()["intervals"], "horizon": self.horizon,
                "budget_s": self.budget, "seconds": round(time.perf_counter() - self.t0, 2),
                "tried": dict(self.tried),
                "method": "the scenario's own schedule, periodic families (all edges / one edge per attack, longest feasible on-time), then "
                          "random schedules as dense as the bounds allow, then local moves on the best "
                          "(edge subset, shift, lengthen), every candidate checked with tightest_Tf/Ta; "
                          "the slowest fitted decay rate over the horizon wins; the budget is checked between batches"}


def worst(sc: Scenario, law: str = "resilient", budget: float = 60.0, seed: int = 0) -> dict:
    return Search(sc, law, budget).run(seed)
