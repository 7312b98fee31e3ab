"""The results table: rows (dicts, the JSON) and their Markdown rendering (pure)."""
from __future__ import annotations

import math

COLUMNS = [("experiment", "experiment"), ("run", "run"), ("ne", "NE x*"),
           ("relative_error", "final rel. error"), ("time_to_1e-6", "time to 1e-6 (s)"),
           ("decay_rate", "decay rate (1/s)"), ("eta", "eta"), ("conditions", "kappa / freq. / dur. ok"),
           ("bounds", "measured Tf, Ta (N0, T0)"), ("network_max_rel_diff", "network vs sim."),
           ("bands", "K seeds: rate median [p05, p95]; time to 1e-6 median [p05, p95]; reached")]


def _q(d, fmt):
    """'median [p05, p95]' of a band ({median, p05, p95}, None: not reached)."""
    if d is None:
        return "--"
    f = [("not reached" if d[k] is None else fmt.format(d[k])) for k in ("median", "p05", "p95")]
    return f"{f[0]} [{f[1]}, {f[2]}]"


def band_cell(row: dict) -> str:
    if "seeds" not in row:
        return "--"
    return (f"K = {row['seeds']}: {_q(row['decay_rate_band'], '{:.4f}')}; {_q(row['time_to_1e-6_band'], '{:.2f}')}; "
            f"{row['seeds_reached']}/{row['seeds']}")


def _num(v, fmt="{:.3g}", none="--"):
    if v is None:
        return none
    if isinstance(v, float) and not math.isfinite(v):
        return "inf"
    return fmt.format(v)


def _yn(v):
    return "--" if v is None else ("yes" if v else "no")


def cells(row: dict) -> list[str]:
    if "cells" in row:  # the loss map: one row per law, counts instead of one run's numbers
        conv = (f"1e-6 on {row['converged_cells']}/{row['cells']} cells; "
                f"{row['theorem_cells_converged']}/{row['theorem_cells']} of the theorem's"
                + (f"; rho < 1 on {row['rho_below_1_cells']}/{row['cells']}" if "rho_below_1_cells" in row else ""))
        return [row["experiment"], row["run"], ", ".join(f"{v:.4f}" for v in row["ne"]), conv, "--", "--", "--",
                f"{_yn(row['kappa_ok'])} / void / per cell", "Tf = P, Ta = 1/duty (1, duty(1-duty)P)", "--", "--"]
    conds = f"{_yn(row['kappa_ok'])} / {_yn(row['frequency_ok'])} / {_yn(row['duration_ok'])}"
    bounds = (f"{_num(row['Tf'], none='inf')}, {_num(row['Ta'], none='inf')} "
              f"({_num(row['N0'], '{:g}')}, {_num(row['T0'], '{:g}')})")
    if row.get("worst"):  # nashnet worst: the slowest rate found, the bundled one, the theorem's guarantee
        g = row["guaranteed_rate"]
        rate = (f"worst found {_num(row['decay_rate'], '{:.4f}')} ({row['tried']} schedules, {row['budget_s']:g} s); "
                f"bundled {_num(row['bundled_decay_rate'], '{:.4f}')}; theorem's guarantee "
                + (f"eta/2 = {g:.4f}" if g is not None else "none (conditions fail)" if not row["conditions_hold"]
                   else "none (not the theorem's law)"))
        return [row["experiment"], row["run"], ", ".join(f"{v:.4f}" for v in row["ne"]), "--", "--", rate,
                _num(row["eta"], "{:.3g}", "undefined"), conds, bounds, "--", "--"]
    ne = ", ".join(f"{v:.4f}" for v in row["ne"])
    if len(row["ne"]) > 6:
        ne = ", ".join(f"{v:.4g}" for v in row["ne"][:3]) + f", ... ({len(row['ne'])})"
    t = row["time_to_1e-6"]
    return [row["experiment"], row["run"], ne, _num(row["relative_error"], "{:.2e}"),
            "not reached" if t is None else f"{t:.2f}", _num(row["decay_rate"], "{:.3f}"),
            _num(row["eta"], "{:.3g}", "undefined"), conds, bounds, _num(row["network_max_rel_diff"], "{:.1e}"), band_cell(row)]


def markdown(rows: list[dict]) -> str:
    head = [h for _, h in COLUMNS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(c.replace("|", "/") for c in cells(r)) + " |" for r in rows]
    return "\n".join(lines) + "\n"
