"""Reference simulator throughput: steps per second for N = 5, 20 and 100 players
(energy game, b_i = 5 i + 5, ring-with-chords digraph, under a bounded random schedule), and
``nashnet.simulate`` against a lean numpy loop of the same step (energy game, no attacks),
interleaved in one run: the ratio is what the simulator's generality costs.

    python bench/bench_simulator.py [--steps 10000] [--rounds 3] [--lean-only] [--calls]

--calls: what one numpy call of the step loop costs on the arrays it sees (energy game, N = 5
and 10), each form beside the one it replaced, interleaved in one run: np.take against X.take,
np.diagonal against X.diagonal, ndarray.sum against np.add.reduce, and the game's gradient
against the same expression with its constant part (2 a) hoisted out.

Targets on a 2-core machine: N = 100 runs 10,000 steps in under 2 s; N = 5 and N = 100 within
1.5x of the lean loop."""
import time

from _common import parser
import numpy as np

import nashnet


def scenario(N: int, steps: int, attack: bool = True):
    d = {
        "name": f"bench-{N}",
        "game": {"kind": "energy", "a": [1.0] * N, "b": [5.0 * i + 5 for i in range(1, N + 1)], "c": 0.1, "d": 10},
        "graph": {"kind": "ring_chords"},
        "algorithm": {"kappa": 10, "step": 0.01, "duration": steps * 0.01},
        "attack": ({"kind": "random", "seed": 1, "N0": 1, "Tf": 2.0, "T0": 0.5, "Ta": 3.0}
                   if attack else {"kind": "none"}),
    }
    return nashnet.scenario_from_dict(d)


def bench(N: int, steps: int, kind: str = "resilient") -> dict:
    sc = scenario(N, steps)
    if kind != "resilient":
        sc = sc.with_changes(kind="baseline")
    sc.x_star  # solve the NE outside the timed part
    t0 = time.perf_counter()
    res = nashnet.simulate(sc)
    dt = time.perf_counter() - t0
    return {"N": N, "kind": kind, "steps": res.steps, "seconds": dt, "steps_per_s": res.steps / dt,
            "final_error": res.relative_error}


def _slots(sc):
    """(N, D, S, W): receiver i's in-edges in D = max in-degree slots, S the senders (padding:
    i itself), W the weights kappa a_ij (padding: 0)."""
    G, N = sc.graph, sc.game.N
    rcv, snd = G.edges[:, 0], G.edges[:, 1]
    D = int(np.bincount(rcv, minlength=N).max())
    S = np.tile(np.arange(N)[:, None], (1, D))
    W = np.zeros((N, D))
    fill = np.zeros(N, int)
    for i, j in zip(rcv, snd):
        S[i, fill[i]], W[i, fill[i]] = j, sc.law.kappa * G.A[i, j]
        fill[i] += 1
    return N, D, S, W


def lean_loop(sc, steps: int):
    """The reference: the energy game's step with no attacks and nothing else. In-edges are
    gathered per receiver into max-in-degree slots with zero-weight padding; no reduceat."""
    g, law = sc.game, sc.law
    N, D, S, W = _slots(sc)
    Wsum, W3 = W.sum(axis=1)[:, None], W[:, :, None]
    a, b, c, d = g.a, g.b, g.c, g.d
    X, xs, h = np.array(sc.X0, float), sc.x_star, law.h
    idx = np.arange(N)
    err = np.empty(steps + 1)
    denom = np.sqrt(N) * np.linalg.norm(xs)
    for k in range(steps + 1):
        err[k] = np.linalg.norm(X - xs) / denom
        if k == steps:
            break
        e = (W3 * X[S]).sum(axis=1) - Wsum * X
        own = X[idx, idx]
        e[idx, idx] -= 2 * a * (own - b) + c * X.sum(axis=1) + d + c * own
        X = X + h * e
    return X, err


def lean_slots(sc, steps: int):
    """The leaner reference (issue 20): the same step, the in-edges gathered one in-degree slot
    at a time (one ``X[S[:, s]]`` per slot, zero-weight padding) instead of one 3-D gather."""
    g, law = sc.game, sc.law
    N, D, S, W = _slots(sc)
    Wsum = W.sum(axis=1)[:, None]
    cols = [S[:, s].copy() for s in range(D)]
    ws = [W[:, s, None].copy() for s in range(D)]
    a, b, c, d = g.a, g.b, g.c, g.d
    X, xs, h = np.array(sc.X0, float), sc.x_star, law.h
    idx = np.arange(N)
    err = np.empty(steps + 1)
    denom = np.sqrt(N) * np.linalg.norm(xs)
    for k in range(steps + 1):
        err[k] = np.linalg.norm(X - xs) / denom
        if k == steps:
            break
        e = ws[0] * X[cols[0]]
        for s in range(1, D):
            e += ws[s] * X[cols[s]]
        e -= Wsum * X
        own = X[idx, idx]
        e[idx, idx] -= 2 * a * (own - b) + c * X.sum(axis=1) + d + c * own
        X = X + h * e
    return X, err


def versus_lean(steps: int, rounds: int) -> None:
    print(f"\nnashnet.simulate against the lean loop, energy game, no attacks, {steps} steps, {rounds} rounds")
    print("lean: one 3-D gather of the in-edges; slots: one gather per in-degree slot (the leaner); ratios "
          "are simulate's time over each")
    print(f"{'N':>4} {'lean s':>8} {'slots s':>8} {'simulate s':>11} {'x lean':>7} {'x slots':>8} "
          f"{'+ baselines s':>14} {'x slots':>8}  max |diff|")
    for N in (5, 100):
        sc = scenario(N, steps, attack=False)
        sc.x_star
        rows = []
        for _ in range(rounds):
            t = time.perf_counter()
            X, _ = lean_loop(sc, steps)
            tl = time.perf_counter() - t
            t = time.perf_counter()
            X2, _ = lean_slots(sc, steps)
            tq = time.perf_counter() - t
            assert np.max(np.abs(X2 - X)) < 1e-9
            t = time.perf_counter()
            res = nashnet.simulate(sc)
            ts = time.perf_counter() - t
            t = time.perf_counter()
            nashnet.simulate(sc, compare_baseline=True)
            tb = time.perf_counter() - t
            rows.append((tl, tq, ts, tb, float(np.max(np.abs(X - np.asarray(res.final_estimates))))))
        for tl, tq, ts, tb, diff in rows:
            print(f"{N:>4} {tl:>8.3f} {tq:>8.3f} {ts:>11.3f} {ts / tl:>7.2f} {ts / tq:>8.2f} {tb:>14.3f} "
                  f"{tb / tq:>8.2f}  {diff:.1e}")


def per_call(rounds: int, number: int = 20_000) -> None:
    """us per call, the best of ``rounds`` interleaved repeats; each pair gives the same bits."""
    import timeit

    print(f"\nus per call (best of {rounds} interleaved repeats of {number:,} calls); "
          "ratio = the second form's time over the first's")
    print(f"{'N':>4} {'call':>34} {'first us':>9} {'second us':>10} {'ratio':>6}")
    for N in (5, 10):
        sc = scenario(N, 100)
        g = sc.game
        X = np.random.default_rng(1).normal(size=(N, N))
        rows = np.roll(np.arange(N), 1)
        own, total = X.diagonal(), np.add.reduce(X, 1)
        grad, a2, b, c, d = type(g).gradient, 2 * g.a, g.b, g.c, g.d

        def hoisted(own, total):
            return a2 * (own - b) + c * total + d + c * own

        assert np.array_equal(grad(g, own, total), hoisted(own, total))
        pairs = [("np.take(X, rows, 0) / X.take", lambda: np.take(X, rows, axis=0), lambda: X.take(rows, axis=0)),
                 ("np.diagonal(X) / X.diagonal()", lambda: np.diagonal(X), lambda: X.diagonal()),
                 ("X.sum(axis=1) / np.add.reduce", lambda: X.sum(axis=1), lambda: np.add.reduce(X, 1)),
                 ("gradient / 2a hoisted", lambda: grad(g, own, total), lambda: hoisted(own, total))]
        for label, first, second in pairs:
            t1 = t2 = float("inf")
            for _ in range(rounds):
                t1 = min(t1, timeit.timeit(first, number=number) / number * 1e6)
                t2 = min(t2, timeit.timeit(second, number=number) / number * 1e6)
            print(f"{N:>4} {label:>34} {t1:>9.2f} {t2:>10.2f} {t2 / t1:>6.2f}")


def main():
    ap = parser(__doc__, steps=10_000, rounds=3)
    ap.add_argument("--lean-only", action="store_true", help="only the comparison with the lean loop")
    ap.add_argument("--calls", action="store_true", help="only the per-call costs of the step loop's numpy calls")
    args = ap.parse_args()
    if args.calls:
        per_call(args.rounds)
        return
    if not args.lean_only:
        print(f"{'N':>4} {'law':>10} {'steps':>7} {'seconds':>8} {'steps/s':>10} {'final err':>10}")
        for N in (5, 20, 100):
            for kind in ("resilient", "baseline"):
                r = bench(N, args.steps, kind)
                print(f"{r['N']:>4} {r['kind']:>10} {r['steps']:>7} {r['seconds']:>8.3f} "
                      f"{r['steps_per_s']:>10.0f} {r['final_error']:>10.2e}")
    versus_lean(args.steps, args.rounds)


if __name__ == "__main__":
    main()
