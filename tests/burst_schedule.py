"""An example schedule kind in one module (docs/extending.md): ``count`` bursts of ``length``
seconds, one every ``every`` seconds from ``start``, on the table's ``edges``. Importing it
registers ``[attack] kind = "burst"`` (a scenario may name it ``"burst_schedule:burst"``, so
that every process of ``nashnet run`` imports it too)."""
from nashnet.core.attack_kinds import register_schedule
from nashnet.core.errors import ScenarioError
from nashnet.core.schedule import Schedule


def build(a, run, f):  # the [attack] table -> the Schedule; run: graph, horizon, h, all_edges
    edges = f.edges(a, run.graph)
    start = f.num(a, "start", "attack", 0.0, nonneg=True)
    length = f.num(a, "length", "attack", positive=True)
    every = f.num(a, "every", "attack", positive=True)
    count = f.num(a, "count", "attack", integer=True, positive=True)
    if length >= every:
        raise ScenarioError("attack.length", f"{length:g} s bursts {every:g} s apart overlap; make it < every")
    f.interval_count(every, run.horizon, run.h, "attack.every")
    bursts = [start + m * every for m in range(count) if start + m * every < run.horizon]
    return Schedule.from_intervals([{"edge": list(e), "start": s, "duration": length} for s in bursts for e in edges],
                                   run.all_edges, run.horizon)


register_schedule("burst", {"edges", "start", "length", "every", "count"}, build)
