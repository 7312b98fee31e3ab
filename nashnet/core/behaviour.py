"""Attack behaviours: what the jammer does to one edge's step-k message (pure: no I/O of its
own; a ``"module:name"`` is imported as ``game.gradient``'s module is).

The schedule (``schedule.py``) says *when* a channel is denied; a behaviour says *what* denying
does to the message: today's ``drop`` throws a denied edge's message away and forwards every
other. ``Behaviour.decide(denied, edge, k)`` is the one definition; the jammer asks it for each
step (``dropped``) and the simulator's (steps, E) mask is built from the same answers
(``denied_mask``), so a networked run and ``nashnet.simulate`` read one decision.

A ``Decision`` is a small named tuple, ``(kind, steps)``: ``FORWARD`` and ``DROP`` today; a
delay of n steps or a duplicate is one more kind, announced in the behaviour's ``kinds``. The
simulator and the jammer carry out forward and drop only: a behaviour that may decide anything
else is refused by both (``UnsupportedBehaviour``), never run with a different meaning.

A behaviour kind is a name in ``BEHAVIOURS`` (``register_behaviour``), which a scenario selects
with ``[attack] behaviour = "name"`` (default ``"drop"``), or ``"package.module:name"`` for one
that the module registers when imported (so that a jammer process started by ``nashnet run``
finds it too). docs/extending.md, "A new attack behaviour"."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import schedule as sched
from .errors import ScenarioError
from .registry import lookup

Edge = tuple[int, int]


class Decision(NamedTuple):
    """What happens to one edge's step-k message: ``kind`` is "forward" or "drop" (later
    e.g. "delay", with ``steps`` the delay)."""

    kind: str
    steps: int = 0


FORWARD = Decision("forward")
DROP = Decision("drop")
MASKABLE = frozenset({"forward", "drop"})  # what a yes/no mask (simulator, batch loop, jammer) can express


class UnsupportedBehaviour(ScenarioError):
    """A behaviour whose decisions the simulator or the jammer cannot carry out (one line, on
    the ``attack.behaviour`` field, as every scenario error)."""

    def __init__(self, message):
        super().__init__("attack.behaviour", message)


class Behaviour:
    """The decision for each edge's step-k message. A subclass writes ``decide``, a pure
    function of its arguments (the jammer and the simulator each call it on their own), and
    sets ``kinds`` if it may return more than forward and drop; ``register_behaviour`` names
    the instance.

    ``dropped`` (the jammer's question, once per step) and ``mask`` (the simulator's, once per
    run) derive from ``decide``; a behaviour may override them for speed (``drop`` does)."""

    name = "behaviour"
    kinds = MASKABLE

    def decide(self, denied: frozenset, edge: Edge, k: int) -> Decision:
        """The decision for ``edge``'s step-k message; ``denied``: the schedule's denied edges at k."""
        raise NotImplementedError

    def dropped(self, denied: frozenset, k: int, edges) -> frozenset:
        """The edges among ``edges`` whose step-k message is dropped (all others are forwarded)."""
        out = []
        for e in edges:
            d = self.decide(denied, e, k)
            if d.kind == "drop":
                out.append(e)
            elif d.kind != "forward":
                raise UnsupportedBehaviour(f"{self.name!r} decided {d!r} for edge {list(e)} at step {k}, "
                                           f"not one of its kinds that can be carried out (forward, drop)")
        return frozenset(out)

    def mask(self, denied: np.ndarray, edges) -> np.ndarray:
        """(steps, E) bool from the schedule's (steps, E) mask (columns in ``edges`` order): True
        where the message is dropped."""
        out = np.zeros_like(denied)
        col = {e: c for c, e in enumerate(edges)}
        for k in range(len(denied)):
            d = frozenset(e for e, on in zip(edges, denied[k]) if on)
            for e in self.dropped(d, k, edges):
                out[k, col[e]] = True
        return out

    def __repr__(self) -> str:
        return f"<attack behaviour {self.name!r}>"


class Drop(Behaviour):
    """Today's jammer: a denied edge's message is dropped, every other one forwarded."""

    name = "drop"

    def decide(self, denied, edge, k):
        return DROP if edge in denied else FORWARD

    def dropped(self, denied, k, edges):
        return denied  # decide, for every edge at once: the jammer's fast path

    def mask(self, denied, edges):
        return denied


# ----------------------------------------------------------------------- the registry

BEHAVIOURS: dict[str, Behaviour] = {}


def register_behaviour(name: str, behaviour: Behaviour) -> Behaviour:
    """Make ``[attack] behaviour = name`` known. A behaviour kind is one module: a Behaviour
    subclass plus this call (its instance is named ``name`` from then on)."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"an attack behaviour is a name like 'drop', got {name!r}")
    if name in BEHAVIOURS:
        raise ValueError(f"attack behaviour {name!r} is already registered")
    if not isinstance(behaviour, Behaviour):
        raise ValueError(f"attack behaviour {name!r}: expected a Behaviour instance, got {behaviour!r}")
    behaviour.name = name  # what its errors and the schedule digest call it
    BEHAVIOURS[name] = behaviour
    return behaviour


def unregister_behaviour(name: str) -> None:
    """Forget a behaviour (tests that register one clean up with this)."""
    BEHAVIOURS.pop(name)


def behaviour(spec, field: str = "attack.behaviour") -> Behaviour:
    """The behaviour a scenario names: a registered name, or ``package.module:name`` (the module
    is imported first, and registers ``name``). Else one ScenarioError line listing the known."""
    return lookup(spec, BEHAVIOURS, field, "behaviour")


def check_maskable(b: Behaviour, who: str = "the simulator") -> None:
    """Refuse a behaviour that may decide something other than forward or drop: ``who`` (the
    simulator's mask, the jammer) could only run it with another meaning."""
    other = sorted(set(b.kinds) - MASKABLE)
    if other:
        raise UnsupportedBehaviour(f"{b.name!r} may {' or '.join(other)} a message, which {who} cannot "
                                   f"model (it forwards or drops); use a behaviour that only drops")


def denied_mask(schedule: "sched.Schedule", b: Behaviour, h: float, steps: int, edge_index=None) -> np.ndarray:
    """(steps, E) bool, True where edge e's step-k message is dropped under behaviour ``b``:
    the mask the simulator and the batched loop take. ``edge_index``: the columns' edges, in
    order (default ``schedule.edges``), as for ``schedule.denied_steps``."""
    check_maskable(b)
    edges = [tuple(int(v) for v in e) for e in (schedule.edges if edge_index is None else edge_index)]
    return b.mask(sched.denied_steps(schedule, h, steps, edges), edges)


register_behaviour("drop", Drop())
