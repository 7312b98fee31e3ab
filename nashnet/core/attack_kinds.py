"""The schedule kinds a scenario's ``[attack] kind = ...`` may name: a registry, as the games'.

A kind turns its ``[attack]`` table into a ``Schedule`` (when each channel is denied); the
behaviour (``nashnet.core.behaviour``) says what the jammer does to a message on a denied one.
The built-in kinds (none, intervals, periodic, random) register themselves in
``nashnet.core.scenario``; another is one module with a ``register_schedule`` call
(docs/extending.md), named ``kind = "module:name"`` where every process must import it. Every
process of a run builds the schedule itself, and the processes compare the built schedule's
digest at Start, so a kind must be a pure function of its table and the run (graph, horizon,
step)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from .registry import lookup

# Keys every kind's table may have besides its own: the kind's name and the behaviour.
COMMON_FIELDS = frozenset({"kind", "behaviour"})


@dataclass(frozen=True)
class ScheduleKind:
    """``[attack] kind = name``. ``fields``: the keys its table may have (any other is a
    one-line error listing these); ``build(table, run, f)``: the Schedule, with ``run`` the
    graph, horizon (s), step h and every edge of the graph as (i, j) tuples, and ``f`` the
    scenario's field helpers (``f.num``, ``f.edges``, ``f.interval_count``), whose errors
    name the field."""

    name: str
    fields: frozenset
    build: Callable


SCHEDULES: dict[str, ScheduleKind] = {}


def register_schedule(name: str, fields, build: Callable) -> ScheduleKind:
    """Make ``[attack] kind = name`` known to scenario files."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"a schedule kind is a name like 'periodic', got {name!r}")
    if name in SCHEDULES:
        raise ValueError(f"schedule kind {name!r} is already registered")
    kind = SCHEDULES[name] = ScheduleKind(name, frozenset(fields) | COMMON_FIELDS, build)
    return kind


def unregister_schedule(name: str) -> None:
    """Forget a kind (tests that register one clean up with this)."""
    SCHEDULES.pop(name)


def schedule_kind(spec, field: str = "attack.kind") -> ScheduleKind:
    """The kind a scenario names: a registered name, or ``package.module:name`` (the module is
    imported first, and registers ``name``: how the processes of ``nashnet run`` learn it).
    Else one ScenarioError line listing the known kinds."""
    return lookup(spec, SCHEDULES, field, "schedule kind")
