"""The results table: rows (dicts, the JSON) and their Markdown rendering (pure)."""
from __future__ import annotations

import math

COLUMNS = [("experiment", "experiment"), ("run", "run"), ("ne", "NE x*"),
           ("relative_error", "final rel. error"), ("time_to_1e-6", "time to 1e-6 (s)"),
           ("decay_rate", "decay rate (1/s)"), ("eta", "eta"), ("conditions", "kappa / freq. / dur. ok"),
           ("bounds", "measured Tf, Ta (N0, T0)"), ("network_max_rel_diff", "network vs sim.")]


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
                f"{_yn(row['kappa_ok'])} / void / per cell", "Tf = P, Ta = 1/duty (1, duty(1-duty)P)", "--"]
    ne = ", ".join(f"{v:.4f}" for v in row["ne"])
    if len(row["ne"]) > 6:
        ne = ", ".join(f"{v:.4g}" for v in row["ne"][:3]) + f", ... ({len(row['ne'])})"
    conds = f"{_yn(row['kappa_ok'])} / {_yn(row['frequency_ok'])} / {_yn(row['duration_ok'])}"
    bounds = (f"{_num(row['Tf'], none='inf')}, {_num(row['Ta'], none='inf')} "
              f"({_num(row['N0'], '{:g}')}, {_num(row['T0'], '{:g}')})")
    t = row["time_to_1e-6"]
    return [row["experiment"], row["run"], ne, _num(row["relative_error"], "{:.2e}"),
            "not reached" if t is None else f"{t:.2f}", _num(row["decay_rate"], "{:.3f}"),
            _num(row["eta"], "{:.3g}", "undefined"), conds, bounds, _num(row["network_max_rel_diff"], "{:.1e}")]


def markdown(rows: list[dict]) -> str:
    head = [h for _, h in COLUMNS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(c.replace("|", "/") for c in cells(r)) + " |" for r in rows]
    return "\n".join(lines) + "\n"
