"""Numbers for the results table, computed from an error curve (pure: no I/O)."""
from __future__ import annotations

import math

import numpy as np

FLOOR = 1e-12  # below this the error is round-off, not convergence: not part of the fit


def time_to(t: np.ndarray, err: np.ndarray, tol: float) -> float | None:
    """First time the relative error is below ``tol`` (None if never)."""
    below = np.flatnonzero(np.asarray(err) < tol)
    return float(t[below[0]]) if len(below) else None


def decay_rate(t: np.ndarray, err: np.ndarray, floor: float = FLOOR) -> float | None:
    """Exponential rate r of err ~ C exp(-r t), least squares on ln(err) over the converging
    part: from the first time the error is a tenth of its start (past the transient) until it
    reaches round-off. None with fewer than 10 usable points (or a non-finite curve)."""
    t, err = np.asarray(t, float), np.asarray(err, float)
    if len(err) == 0 or not np.all(np.isfinite(err)):
        return None
    past = np.flatnonzero(err < 0.1 * err[0])
    start = past[0] if len(past) else 0
    use = (np.arange(len(err)) >= start) & (err > floor)
    if use.sum() < 10:
        return None
    slope = np.polyfit(t[use], np.log(err[use]), 1)[0]
    return float(-slope)


def converged(err_final: float, tol: float = 1e-6) -> bool:
    return bool(math.isfinite(err_final) and err_final < tol)


def max_rel_diff(net_err: np.ndarray, sim_err: np.ndarray, net_final, sim_final) -> float:
    """Largest relative difference between a networked run and the simulator: over the whole
    error curve (steps the network saw whole) and over the final estimates."""
    a, b = np.asarray(net_err, float), np.asarray(sim_err, float)
    n = min(len(a), len(b))
    a, b = a[:n], b[:n]
    seen = np.isfinite(a)
    curve = float(np.max(np.abs(a[seen] - b[seen]) / np.maximum(np.abs(b[seen]), 1e-300))) if seen.any() else math.inf
    xf, xs = np.asarray(net_final, float), np.asarray(sim_final, float)
    final = float(np.linalg.norm(xf - xs) / max(np.linalg.norm(xs), 1e-300))
    return max(curve, final)
