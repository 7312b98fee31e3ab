"""The loss map's exact convergence: for every cell (a periodic all-channel attack whose period
and on-time are whole numbers of steps, so the step-level schedule is exactly periodic) and
every law, the spectral radius rho of the Euler closed loop's period map and the exact rate
-ln(rho)/P (nashnet.core.exact). Pure computation; no horizon, no threshold."""
from __future__ import annotations

import numpy as np

from ..core import exact


def whole_steps(periods, h: float) -> np.ndarray:
    """Periods rounded to whole numbers of steps (s): the schedule is then periodic at step level."""
    return np.maximum(1, np.round(np.asarray(periods, float) / h)) * h


def cells(masks: np.ndarray, periods, h: float):
    """Per cell: (steps per period, denied steps per period, degenerate reason or "", the
    period's (P,) mask), after
    checking that the cell's whole mask repeats its first period."""
    out = []
    for mask, P in zip(masks, periods):
        Ps = int(round(P / h))
        one = exact.step_period(mask[:, None], Ps)[:, 0]
        on = int(one.sum())
        why = ("blackout at step level: the off-time is shorter than one step" if on == Ps
               else "no attack at step level: the on-time is shorter than one step" if on == 0 else "")
        out.append((Ps, on, why, one))
    return out


def lossmap_exact(sc, laws, masks: np.ndarray, periods, shape) -> dict:
    """{label: {"log_rho", "rho", "exact_rate", "orbit_min", "orbit_max"} arrays of ``shape``}
    and "cells": [(P steps, on steps, degenerate, mask)] in the masks' order. ``laws``: (label, Law)."""
    h = sc.law.h
    info = cells(masks, periods, h)
    E = len(sc.graph.edges)
    out = {"cells": info}
    for label, law in laws:
        log_rho = np.empty(len(info))
        omin = np.full(len(info), np.nan)
        omax = np.full(len(info), np.nan)
        for b, (_, _, _, one) in enumerate(info):
            per = np.repeat(one[:, None], E, axis=1)  # every channel denied together
            pm = exact.period_map(sc.game, sc.graph, law, per, sc.x_star)
            log_rho[b] = pm.log_rho
            if pm.orbit_error is not None:
                omin[b], omax[b] = pm.orbit_error
        P = np.array([c[0] for c in info]) * h
        with np.errstate(over="ignore"):
            rho = np.exp(log_rho)
        out[label] = {"log_rho": log_rho.reshape(shape), "rho": rho.reshape(shape),
                      "exact_rate": (-log_rho / P).reshape(shape),
                      "converges": (log_rho < -exact.MARGIN).reshape(shape),
                      "orbit_min": omin.reshape(shape), "orbit_max": omax.reshape(shape)}
    return out


CSV_COLUMNS = ["period_steps", "on_steps", "rho", "ln_rho", "exact_rate", "rho_below_1", "orbit_error_min",
               "orbit_error_max", "degenerate"]


def csv_fields(ex: dict, label: str, a: int, b: int) -> list[str]:
    """The exact columns of cell (duty row a, period column b) for one law, as CSV text."""
    e = ex[label]
    ncol = e["rho"].shape[1]
    Ps, on, why, _ = ex["cells"][a * ncol + b]

    def num(v):
        return "" if not np.isfinite(v) else f"{v:.6e}"
    rho = float(e["rho"][a, b])
    return [str(Ps), str(on), "inf" if rho == np.inf else f"{rho:.9e}", f"{float(e['log_rho'][a, b]):.9e}",
            f"{float(e['exact_rate'][a, b]):.6e}",
            str(int(e["converges"][a, b])), num(e["orbit_min"][a, b]), num(e["orbit_max"][a, b]), why]


def finding(label: str, e: dict, info) -> str:
    conv = e["converges"]
    s = (f"{label}: rho < 1 (converges, at the exact rate -ln(rho)/P, no horizon) on {int(conv.sum())} of "
         f"{conv.size} cells")
    if conv.any():
        r = e["exact_rate"][conv]
        s += f"; exact rate {r.min():.3g} to {r.max():.3g} 1/s there"
    om = e["orbit_max"][conv]
    if np.isfinite(om).any() and np.nanmin(e["orbit_min"][conv]) > 1e-9:
        s += (f"; its limit is a periodic orbit, not the NE: relative error {np.nanmin(e['orbit_min'][conv]):.3g} "
              f"to {np.nanmax(om):.3g} from the NE")
    return s


def degenerate_finding(info, periods, duties) -> str:
    bad = [(P, d, why) for (_, _, why, _), P, d in zip(info, periods, duties) if why]
    s = ("periods and on-times are whole numbers of steps (h), so every cell's step-level schedule is "
         "exactly periodic")
    if bad:
        s += "; degenerate cells: " + "; ".join(f"P = {P:g} s, duty {d:.2f} ({why})" for P, d, why in bad)
    return s
