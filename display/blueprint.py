"""The default Rerun layout of one or more runs, beside the code that logs what it shows
(:mod:`nashnet.display.entities`; the entity paths come from :func:`entities.paths`).

Left: per run, a tab per player with its estimates x^i_j(t) against the NE (paper Fig. 5b)
and a tab with every player's action x_i(t); below, the relative error of every run overlaid
(log10, Fig. 5c). Right: the attack timeline per edge (Fig. 5a), each player's psi per
channel, the digraph with the edges up at the current time, and the event log.
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun.blueprint as rrb
from rerun.encodings import TimeRange

from .entities import paths

__all__ = ["default_blueprint"]


def _axis(t_range: tuple[float, float] | None) -> rrb.TimeAxis | None:
    """The whole run on the time axis (else Rerun centres the plot on the time cursor)."""
    if t_range is None or not t_range[1] > t_range[0]:
        return None
    return rrb.TimeAxis(view_range=TimeRange(start=rrb.TimeRangeBoundary.absolute(seconds=t_range[0]),
                                             end=rrb.TimeRangeBoundary.absolute(seconds=t_range[1])))


def _series(name: str, contents, t_range) -> rrb.TimeSeriesView:
    axis = _axis(t_range)
    return rrb.TimeSeriesView(name=name, contents=contents, **({"axis_x": axis} if axis else {}))


def _states(name: str, origin: str, t_range) -> rrb.StateTimelineView:
    axis = _axis(t_range)
    return rrb.StateTimelineView(name=name, origin=origin, **({"time_view": axis} if axis else {}))


def _run_views(name: str, n_players: int, t_range=None) -> rrb.Container:
    p = paths(name)
    tabs: list[rrb.View] = [_series(f"{name}: actions x_i vs NE", [f"{p['actions']}/**", p["ne"]], t_range)]
    for j in range(1, n_players + 1):
        tabs.append(_series(f"{name}: player {j} estimates x^{j} vs NE", [f"{p['estimates']}/p{j}", p["ne"]], t_range))
    return rrb.Tabs(*tabs, name=f"{name}: estimates")


def _run_side(name: str, t_range=None) -> rrb.Container:
    p = paths(name)
    return rrb.Vertical(
        _states(f"{name}: attacks per edge (jammer)", p["attack"], t_range),
        rrb.Tabs(
            _states(f"{name}: psi per player and channel", p["psi"], t_range),
            _states(f"{name}: links as observed", p["link"], t_range),
        ),
        rrb.Tabs(
            rrb.Spatial2DView(name=f"{name}: network (red = denied)", origin=p["net"]),
            rrb.GraphView(name=f"{name}: edges up", origin=p["graph"]),
        ),
        rrb.TextLogView(name=f"{name}: events", origin=p["events"]),
        row_shares=[2, 2, 3, 2],
        name=f"{name}: attacks",
    )


def default_blueprint(runs: Sequence[tuple[str, int]], timeline: str = "t",
                      t_range: tuple[float, float] | None = None) -> rrb.Blueprint:
    """``runs``: (name, number of players) of each run in the recording; ``t_range``: the
    algorithm time span to show (seconds; None: Rerun's default, which follows the cursor)."""
    runs = list(runs) or [("run", 0)]
    views = [_run_views(name, n, t_range) for name, n in runs]
    left = rrb.Vertical(
        rrb.Tabs(*views) if len(views) > 1 else views[0],
        _series("relative error ||x - 1(x)x*|| / ||1(x)x*|| (log10)",
                [paths(name)["error_log10"] for name, _ in runs], t_range),
        row_shares=[3, 2],
    )
    sides = [_run_side(name, t_range) for name, _ in runs]
    right = rrb.Tabs(*sides) if len(sides) > 1 else sides[0]
    return rrb.Blueprint(
        rrb.Horizontal(left, right, column_shares=[3, 2]),
        rrb.TimePanel(timeline=timeline, state="expanded"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )
