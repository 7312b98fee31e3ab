"""The Rerun entities of a run: what replay (in bulk) and live streaming (in batches) log.

:class:`RunEntities` consumes recorded wire messages (topic, bytes, receive time) in the order
they were recorded, decodes them strictly with :mod:`nashnet.core.wire`, buffers what it
learns, and on :meth:`RunEntities.flush` sends everything new as columns with
``send_columns`` on two timelines: ``step`` (sequence, k) and ``t`` (duration, algorithm time
k*h in seconds).  Entity paths, under ``/<run name>`` (see :func:`paths`):

==============================  ==================================================  ==============
entity                          what                                                archetype
==============================  ==================================================  ==============
``estimates/p<j>``              player j's whole estimate x^j(k), one series per m  Scalars (n)
``actions/p<i>``                player i's action x_i(k) = x^i_i(k)                 Scalars (1)
``ne``                          the NE x* (metadata ``ne``), horizontal references  Scalars (n)
``/error/<run>/log10``          log10 ||x - 1(x)x*|| / ||1(x)x*|| (all N present)   Scalars (1)
``/error/<run>/relative``       the same, linear                                    Scalars (1)
``attack/e<i>_<j>``             the jammer's schedule for edge [i, j]               StateChange
``link/e<i>_<j>``               what crossed edge [i, j] (in/<i>): delivered/jammed StateChange
``psi/p<i>/in<j>``              psi(i, j) as receiver i holds it (0 / 1)            StateChange
``psi/p<j>/out<i>``             sender j told channel (i, j) is jammed (-1)         StateChange
``graph``                       the digraph: nodes, and the edges up at each time   GraphNodes/Edges
``net``                         the digraph drawn with denied edges in red          Arrows2D
``events``                      start, end, attacks on/off, late/rejected messages  TextLog
                                (late: from the receivers' reports; rejected: this
                                strict decode and the participants' reports)
==============================  ==================================================  ==============

Rerun 0.41 has no logarithmic plot axis (rerun-io/rerun#6773), hence the log10 series.
An edge [i, j] means i receives from j; in ``graph`` and ``net`` the arrow points the way the
information flows, from j to i.
"""

from __future__ import annotations

import json
import math
import os
import re
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rerun as rr

from nashnet.core import wire
from nashnet.core.keys import KeyParseError, parse_key

__all__ = ["RunInfo", "RunEntities", "paths", "entity_name", "PALETTE"]

# tab10
PALETTE = [
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
]
UP = (46, 160, 67)
DOWN = (220, 40, 40)
MAX_EVENT_LINES = 50  # individual rejected/duplicate lines; the rest are summarised
MAX_PENDING_STEPS = 100_000  # steps waiting for some player's estimate (for the relative error)


def _rgb(c: tuple[int, int, int], a: int = 255) -> int:
    return (c[0] << 24) | (c[1] << 16) | (c[2] << 8) | a


def _u32(colors: Iterable[int]) -> np.ndarray:
    """Packed 0xRRGGBBAA colours as the uint32 array Rerun expects (a bare list of 3 or 4 ints is ambiguous)."""
    return np.asarray(list(colors), dtype=np.uint32)


def _lighter(c: tuple[int, int, int], f: float = 0.55) -> tuple[int, int, int]:
    return tuple(int(v + (255 - v) * f) for v in c)  # type: ignore[return-value]


def entity_name(name: str) -> str:
    """A run name usable as one entity path part."""
    s = re.sub(r"[^A-Za-z0-9_-]+", "_", str(name)).strip("_")
    return s or "run"


def paths(name: str) -> dict[str, str]:
    """The entity paths of run ``name`` (the blueprint uses these)."""
    r = "/" + entity_name(name)
    return {
        "root": r,
        "estimates": f"{r}/estimates",
        "actions": f"{r}/actions",
        "ne": f"{r}/ne",
        "error": f"/error/{entity_name(name)}",
        "error_log10": f"/error/{entity_name(name)}/log10",
        "error_relative": f"/error/{entity_name(name)}/relative",
        "attack": f"{r}/attack",
        "link": f"{r}/link",
        "psi": f"{r}/psi",
        "graph": f"{r}/graph",
        "net": f"{r}/net",
        "events": f"{r}/events",
    }


# The Arrow type of each run property; a value of another type (a doctored metadata record) is
# left out rather than sent, since Rerun keeps the first type it saw under a name.
PROPERTY_TYPES = {"scenario": str, "law": str, "switching": str, "kappa": float, "seed": int, "N": int,
                  "step": float, "attack": str, "run_id": str}


@dataclass
class RunInfo:
    """What replay needs from the metadata records (all optional; inferred when missing)."""

    run: str | None = None
    name: str | None = None
    kind: str | None = None  # algorithm kind: resilient | baseline
    n_players: int | None = None  # N
    n: int | None = None  # length of x
    ne: np.ndarray | None = None
    edges: list[tuple[int, int]] | None = None
    step: float | None = None  # h
    scenario: str | None = None
    raw: dict | None = None  # the scenario file's tables (TOML, or JSON as `nashnet run` writes it)
    path: str | None = None  # where the scenario file was
    algorithm: dict | None = None  # the metadata's algorithm record (values JSON or strings)

    @classmethod
    def from_metadata(cls, md: Mapping[str, Mapping[str, str]]) -> RunInfo:
        info = cls()
        scen = None
        if "scenario" in md and md["scenario"].get("toml"):
            info.scenario = md["scenario"]["toml"]
            info.path = md["scenario"].get("path")
            try:
                scen = tomllib.loads(info.scenario)
            except Exception:
                try:  # `nashnet run` hands its recorder the scenario as JSON
                    scen = json.loads(info.scenario)
                except Exception:
                    scen = None
            info.raw = scen if isinstance(scen, dict) else None
            scen = info.raw
        run = md.get("run", {})
        info.run = run.get("run") or run.get("id")
        info.name = run.get("name")
        alg = dict(md.get("algorithm", {}))
        if not alg and scen:
            alg = {k: str(v) for k, v in scen.get("algorithm", {}).items()}
        info.algorithm = dict(alg)
        info.kind = alg.get("kind") or (scen or {}).get("algorithm", {}).get("kind")
        for key in ("step", "h"):
            if key in alg:
                try:
                    info.step = float(json.loads(alg[key]) if isinstance(alg[key], str) else alg[key])
                    break
                except Exception:
                    pass
        ne = md.get("ne", {}).get("x")
        if ne:
            try:
                info.ne = np.asarray(json.loads(ne), dtype=np.float64).ravel()
                info.n = len(info.ne)
            except Exception:
                info.ne = None
        g = md.get("graph", {})
        if g.get("edges"):
            try:
                info.edges = [(int(i), int(j)) for i, j in json.loads(g["edges"])]
            except Exception:
                info.edges = None
        elif scen and isinstance(scen.get("graph", {}).get("edges"), list):
            info.edges = [(int(i), int(j)) for i, j in scen["graph"]["edges"]]
        if g.get("n"):
            try:
                info.n_players = int(g["n"])
            except ValueError:
                pass
        if info.n_players is None and info.edges:
            info.n_players = max(max(e) for e in info.edges)
        return info

    @property
    def display_name(self) -> str:
        return self.name or self.kind or self.run or "run"

    def properties(self) -> dict[str, Any]:
        """The run's facts as Rerun recording properties (``rr.send_property``): scenario, law,
        switching (when the scenario says), kappa, seed, N, step, attack kind, run id; what is
        not known is left out."""
        raw = self.raw or {}
        alg = {}
        for k, v in (self.algorithm or {}).items():  # the metadata record's strings, then the file's values
            try:
                alg[k] = json.loads(v) if isinstance(v, str) else v
            except ValueError:
                alg[k] = v
        if isinstance(raw.get("algorithm"), dict):
            alg.update(raw["algorithm"])
        att = raw.get("attack", {}) if isinstance(raw.get("attack"), dict) else {}
        law = self.kind or alg.get("kind")
        if law == "baseline" and alg.get("on_loss"):
            law = f"baseline/{alg['on_loss']}"
        name = raw.get("name") if isinstance(raw.get("name"), str) else None
        if name is None and self.path:
            name = os.path.splitext(os.path.basename(self.path))[0]
        props = {"scenario": name, "law": law, "switching": alg.get("switching"), "kappa": alg.get("kappa"),
                 "seed": att.get("seed"), "N": self.n_players, "step": self.step if self.step is not None else alg.get("step"),
                 "attack": att.get("kind"), "run_id": self.run}
        out = {}
        for k, v in props.items():  # one Arrow type per property: Rerun refuses a second type for a name
            want = PROPERTY_TYPES[k]
            if isinstance(v, bool):  # an int to isinstance, never a property here
                continue
            if want is float and isinstance(v, int):
                v = float(v)
            if isinstance(v, want) and (want is not float or math.isfinite(v)):
                out[k] = v
        return out


def send_run_properties(rec: rr.RecordingStream, name: str, info: RunInfo) -> dict[str, Any]:
    """``rr.send_property(name, ...)``: each run in a recording keeps its own properties under its
    name (``resilient``, ``baseline``, ...), so a recording of several runs, and a set of .rrd
    files of a sweep, can be told apart and queried by them. Returns what was sent."""
    props = info.properties()
    if props:
        rec.send_property(name, rr.AnyValues(**props))
    return props


class _Series:
    """Rows of one player's estimates not yet sent."""

    __slots__ = ("k", "t", "x")

    def __init__(self) -> None:
        self.k: list[int] = []
        self.t: list[float] = []
        self.x: list[bytes] = []


@dataclass
class RunStats:
    messages: int = 0
    by_kind: dict[str, int] = field(default_factory=dict)
    rejected: wire.RejectCounter = field(default_factory=wire.RejectCounter)
    late: int = 0  # as the receivers reported it
    rejected_by_participants: int = 0  # as the participants reported it
    duplicates: int = 0
    steps: dict[int, int] = field(default_factory=dict)  # player -> estimates logged
    last_k: dict[int, int] = field(default_factory=dict)
    final: dict[int, list[float]] = field(default_factory=dict)  # player -> last estimate
    error_steps: int = 0
    final_error: float | None = None
    final_error_step: int | None = None  # the last step with every estimate (the run's x(K) is never sent)
    attacks_on: int = 0
    attacks_off: int = 0
    reports: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {
            "messages": self.messages,
            "by_kind": dict(sorted(self.by_kind.items())),
            "rejected": self.rejected.as_dict(),
            "late": self.late,
            "rejected_by_participants": self.rejected_by_participants,
            "duplicates": self.duplicates,
            "steps": {str(j): n for j, n in sorted(self.steps.items())},
            "last_step": {str(j): k for j, k in sorted(self.last_k.items())},
            "final_estimates": {str(j): x for j, x in sorted(self.final.items())},
            "error_steps": self.error_steps,
            "relative_error": self.final_error,
            "relative_error_step": self.final_error_step,
            "attacks_on": self.attacks_on,
            "attacks_off": self.attacks_off,
            "reports": list(self.reports),
        }


class RunEntities:
    """Turns one run's recorded messages into Rerun columns (see the module docstring)."""

    def __init__(self, rec: rr.RecordingStream, info: RunInfo, name: str | None = None) -> None:
        self.rec = rec
        self.info = info
        self.name = entity_name(name or info.display_name)
        self.p = paths(self.name)
        self.stats = RunStats()
        self.N = info.n_players
        self.n = info.n
        self._edges: list[tuple[int, int]] = list(info.edges or [])
        self._edge_set = set(self._edges)
        self._series: dict[int, _Series] = {}
        self._pending_err: dict[int, list] = {}  # k -> [t, count, [x^1..x^N bytes]]
        self._err_rows: list[tuple[int, float, list[bytes]]] = []
        self._last_err_k: int | None = None
        self._psi_last: dict[int, tuple[bytes, bytes]] = {}  # player -> (psi_in, psi_out) last seen
        self._psi_rows: list[tuple[int, int, float, bytes, bytes]] = []
        self._psi_in_state: dict[tuple[int, int], str] = {}
        self._psi_out_state: dict[tuple[int, int], str] = {}
        self._attack_state: dict[tuple[int, int], bool] = {}  # edge -> denied (jammer's schedule)
        self._attack_rows: list[tuple[tuple[int, int], int, float, bool]] = []
        self._lanes_started: set[tuple[int, int]] = set()
        self._link_state: dict[tuple[int, int], bool] = {}  # edge -> jammed (as seen on in/)
        self._link_rows: list[tuple[tuple[int, int], int, float, bool]] = []
        self._graph_state: dict[tuple[int, int], bool] = {}  # edge -> denied, as sent to the graph
        self._graph_changes: list[tuple[tuple[int, int], int, float, bool]] = []
        self._graph_sent = False
        self._graph_edges_sent = 0
        self._events: list[tuple[int, float, str, str]] = []
        self._reject_lines = 0
        self._dup_lines = 0
        self._cur_k = 0
        self._cur_t = 0.0
        self._k_min: int | None = None
        self._t_min = 0.0
        self._ne_sent_k: int | None = None
        self._static_done = False
        self._configured: set[str] = set()
        self._nodes_sent = 0
        self._decode_kw: dict[str, Any] = {}
        self._update_decode_kw()

    # -- input -------------------------------------------------------------------------------
    def _update_decode_kw(self) -> None:
        kw: dict[str, Any] = {}
        if self.info.run:
            kw["run"] = self.info.run
        if self.N:
            kw["players"] = self.N
        if self.n:
            kw["n"] = self.n
        self._decode_kw = kw

    def _event(self, text: str, level: str = "INFO", k: int | None = None, t: float | None = None) -> None:
        self._events.append((self._cur_k if k is None else k, self._cur_t if t is None else t, text, level))

    def add(self, topic: str, data: bytes, log_time: int = 0) -> None:
        """One recorded message, in recording order."""
        st = self.stats
        st.messages += 1
        try:
            parse_key(topic)  # bad_key before anything else
            rec = wire.decode(data, key=topic, **self._decode_kw)
        except KeyParseError:
            self._reject(topic, "bad_key")
            return
        except wire.WireError as e:
            self._reject(topic, e.reason)
            return
        except Exception:
            self._reject(topic, "internal_error")
            return
        st.rejected.accepted += 1
        kind = rec.KIND
        st.by_kind[kind] = st.by_kind.get(kind, 0) + 1
        if kind == "est":
            self._add_estimate(rec)
        elif kind == "bundle":  # per edge: what the jammer let through to rec.dst, and what not
            i, k = rec.dst, rec.k
            t = rec.est[0].t if rec.est else (k * self.info.step if self.info.step else self._cur_t)
            for e in rec.est:
                self._add_delivered(i, e.src, k, t)
            for j in rec.jam:
                self._set_link((i, j), k, t, True)
        elif kind == "attack":
            self._add_attack(rec)
        elif kind == "start":
            extra = f", {_short(rec.data)}" if rec.data else ""
            self._event(f"start: run {rec.run}, epoch_ns {rec.epoch_ns}{extra}", "INFO", 0, 0.0)
        elif kind == "report":
            self._add_report(rec)
        # flag and status messages are counted (by_kind), not drawn

    def _reject(self, topic: str, reason: str) -> None:
        self.stats.rejected.add(reason)
        if self._reject_lines < MAX_EVENT_LINES:
            self._event(f"rejected message on {topic}: {reason}", "WARN")
        elif self._reject_lines == MAX_EVENT_LINES:
            self._event("further rejected messages are counted, not listed", "WARN")
        self._reject_lines += 1

    def _learn_sizes(self, rec: wire.Estimate) -> None:
        if self.N is None:
            self.N = len(rec.psi_in)
        if self.n is None:
            self.n = len(rec.x)
        self._update_decode_kw()

    def _add_estimate(self, rec: wire.Estimate) -> None:
        if self.N is None or self.n is None:
            self._learn_sizes(rec)
        j, k, t = rec.src, rec.k, rec.t
        st = self.stats
        last = st.last_k.get(j)
        if last is not None and k <= last:
            st.duplicates += 1
            if self._dup_lines < MAX_EVENT_LINES:
                self._event(f"player {j}: step {k} again after step {last} (not plotted)", "WARN", k, t)
            self._dup_lines += 1
            return
        st.last_k[j] = k
        if k >= self._cur_k:
            self._cur_k, self._cur_t = k, t
        if self._k_min is None or k < self._k_min:
            self._k_min, self._t_min = k, t
        s = self._series.get(j)
        if s is None:
            s = self._series[j] = _Series()
        xb = rec.x.tobytes()
        s.k.append(k)
        s.t.append(t)
        s.x.append(xb)
        # the relative error needs all N estimates of step k
        if self.info.ne is not None and 1 <= j <= self.N:
            slot = self._pending_err.get(k)
            if slot is None:
                if len(self._pending_err) >= MAX_PENDING_STEPS:  # a player went silent: forget the oldest
                    for old in sorted(self._pending_err)[: MAX_PENDING_STEPS // 2]:
                        del self._pending_err[old]
                slot = self._pending_err[k] = [t, 0, [None] * self.N]
            xs = slot[2]
            if xs[j - 1] is None:
                xs[j - 1] = xb
                slot[1] += 1
                if slot[1] == self.N:
                    self._err_rows.append((k, t, xs))
                    del self._pending_err[k]
        # psi: only its transitions are kept
        psi = (rec.psi_in.tobytes(), rec.psi_out.tobytes())
        if self._psi_last.get(j) != psi:
            self._psi_last[j] = psi
            self._psi_rows.append((j, k, t, psi[0], psi[1]))

    def _add_delivered(self, i: int, j: int, k: int, t: float) -> None:
        self._set_link((i, j), k, t, False)

    def _add_report(self, rec: wire.Report) -> None:
        """The end of a participant; its own word on late and rejected messages becomes events.

        (Late cannot be judged from the recorder's receive order: the jammer's copy of a message
        to the recorder may arrive after the receiver has already used it and moved on.)"""
        st = self.stats
        st.reports.append(rec.role)
        d = rec.data
        self._event(f"end: report from {rec.role}: {_short(d)}", "INFO")
        late = d.get("late")
        if isinstance(late, dict):
            for j, n in sorted(late.items(), key=lambda kv: str(kv[0])):
                if isinstance(n, int) and not isinstance(n, bool) and n > 0:
                    st.late += n
                    self._event(f"late: {rec.role} got {n} messages from player {j} after their deadline "
                                "(counted, not used)", "WARN")
        elif isinstance(late, int) and not isinstance(late, bool) and late > 0:
            st.late += late
            self._event(f"late: {rec.role} got {late} messages after their deadline", "WARN")
        rej = d.get("rejected")
        if isinstance(rej, dict) and isinstance(rej.get("total"), int) and rej["total"] > 0:
            st.rejected_by_participants += rej["total"]
            self._event(f"rejected: {rec.role} rejected {rej['total']} messages: {_short(rej.get('reasons', {}))}", "WARN")

    def _note_edge(self, e: tuple[int, int]) -> None:
        if e not in self._edge_set:
            self._edge_set.add(e)
            self._edges.append(e)

    def _set_link(self, e: tuple[int, int], k: int, t: float, jammed: bool) -> None:
        if e not in self._edge_set:
            self._note_edge(e)
        if self._link_state.get(e) is not jammed:
            self._link_state[e] = jammed
            self._link_rows.append((e, k, t, jammed))

    def _add_attack(self, rec: wire.AttackEvent) -> None:
        e = (rec.edge[0], rec.edge[1])
        self._note_edge(e)
        st = self.stats
        if rec.on:
            st.attacks_on += 1
        else:
            st.attacks_off += 1
        self._event(f"attack {'ON' if rec.on else 'off'}: edge [{e[0]}, {e[1]}] from step {rec.k} (t={rec.t:g})",
                    "WARN" if rec.on else "INFO", rec.k, rec.t)
        if e not in self._attack_state or self._attack_state[e] != rec.on:
            self._attack_state[e] = rec.on
            self._attack_rows.append((e, rec.k, rec.t, rec.on))
            self._graph_changes.append((e, rec.k, rec.t, rec.on))

    # -- output ------------------------------------------------------------------------------
    def _idx(self, k: Iterable[int], t: Iterable[float]) -> list[rr.TimeColumn]:
        return [rr.TimeColumn("step", sequence=np.asarray(k, dtype=np.int64)),
                rr.TimeColumn("t", duration=np.asarray(t, dtype=np.float64))]

    def _send_static(self) -> None:
        rec, p, n = self.rec, self.p, self.n or 0
        for j in range(1, (self.N or 0) + 1):
            rec.log(f"{p['estimates']}/p{j}", rr.SeriesLines(
                names=[f"x^{j}_{m}" for m in range(1, n + 1)],
                colors=_u32([_rgb(PALETTE[(m - 1) % 10]) for m in range(1, n + 1)]), widths=[1.5] * n), static=True)
            rec.log(f"{p['actions']}/p{j}", rr.SeriesLines(
                names=[f"x_{j}"], colors=_u32([_rgb(PALETTE[(j - 1) % 10])]), widths=[2.0]), static=True)
        if self.info.ne is not None:
            rec.log(p["ne"], rr.SeriesLines(
                names=[f"x*_{m}" for m in range(1, n + 1)],
                colors=_u32([_rgb(_lighter(PALETTE[(m - 1) % 10]), 220) for m in range(1, n + 1)]),
                widths=[1.0] * n), static=True)
        rec.log(p["error_log10"], rr.SeriesLines(names=[f"{self.name}: log10 relative error"], widths=[2.0]), static=True)
        rec.log(p["error_relative"], rr.SeriesLines(names=[f"{self.name}: relative error"], widths=[2.0]), static=True)
        self._static_done = True

    def _send_nodes(self) -> None:
        N = self.N or 0
        if not N or self._nodes_sent == N:
            return
        pos = _circle(N)
        ids = [str(i) for i in range(1, N + 1)]
        colors = _u32(_rgb(PALETTE[(i - 1) % 10]) for i in range(1, N + 1))
        self.rec.log(self.p["graph"], rr.GraphNodes(ids, labels=[f"player {i}" for i in ids], positions=pos, colors=colors),
                     static=True)
        self.rec.log(f"{self.p['net']}/nodes", rr.Points2D(pos, radii=0.09, labels=ids, colors=colors, show_labels=True),
                     static=True)
        self._nodes_sent = N

    def flush(self) -> int:
        """Send everything learned since the last flush; returns the number of rows sent."""
        if self.N is None or self.n is None:
            if not self._events:
                return 0
        rows = 0
        if self.n and not self._static_done:
            self._send_static()
        self._send_nodes()
        if self.n:
            rows += self._flush_estimates()
            rows += self._flush_ne()
            rows += self._flush_error()
        if self._psi_rows and self.N:
            rows += self._flush_psi()
        rows += self._flush_states()
        rows += self._flush_graph()
        if self._events:
            ev, self._events = self._events, []
            self.rec.send_columns(self.p["events"], indexes=self._idx([e[0] for e in ev], [e[1] for e in ev]),
                                  columns=rr.TextLog.columns(text=[e[2] for e in ev], level=[e[3] for e in ev]))
            rows += len(ev)
        return rows

    def _flush_estimates(self) -> int:
        rec, p, st, n = self.rec, self.p, self.stats, self.n
        rows = 0
        for j, s in list(self._series.items()):
            if not s.k:
                continue
            self._series[j] = _Series()
            X = np.frombuffer(b"".join(s.x), dtype="<f8").reshape(-1, n)
            idx = self._idx(s.k, s.t)
            rec.send_columns(f"{p['estimates']}/p{j}", indexes=idx, columns=rr.Scalars.columns(scalars=X))
            if 1 <= j <= n:
                rec.send_columns(f"{p['actions']}/p{j}", indexes=idx, columns=rr.Scalars.columns(scalars=X[:, j - 1]))
            st.steps[j] = st.steps.get(j, 0) + len(s.k)
            st.final[j] = X[-1].tolist()
            rows += len(s.k)
        return rows

    def _flush_ne(self) -> int:
        """The NE as horizontal references: a point at the first step and one at the latest."""
        if self.info.ne is None or self._k_min is None or self._ne_sent_k == self._cur_k:
            return 0
        if self._ne_sent_k is None and self._k_min != self._cur_k:
            ks, ts = [self._k_min, self._cur_k], [self._t_min, self._cur_t]
        else:
            ks, ts = [self._cur_k], [self._cur_t]
        self.rec.send_columns(self.p["ne"], indexes=self._idx(ks, ts),
                              columns=rr.Scalars.columns(scalars=np.tile(self.info.ne, (len(ks), 1))))
        self._ne_sent_k = self._cur_k
        return len(ks)

    def _flush_error(self) -> int:
        if not self._err_rows:
            return 0
        rows, self._err_rows = self._err_rows, []
        N, n, ne = self.N, self.n, self.info.ne
        ks = [r[0] for r in rows]
        ts = [r[1] for r in rows]
        X = np.frombuffer(b"".join(b"".join(r[2]) for r in rows), dtype="<f8").reshape(len(ks), N * n)
        ref = np.tile(ne, N)
        denom = float(np.linalg.norm(ref)) or 1.0
        err = np.linalg.norm(X - ref, axis=1) / denom
        lg = np.log10(np.maximum(err, 1e-300))
        idx = self._idx(ks, ts)
        self.rec.send_columns(self.p["error_relative"], indexes=idx, columns=rr.Scalars.columns(scalars=err))
        self.rec.send_columns(self.p["error_log10"], indexes=idx, columns=rr.Scalars.columns(scalars=lg))
        st = self.stats
        st.error_steps += len(ks)
        last = int(np.argmax(ks))
        if self._last_err_k is None or ks[last] >= self._last_err_k:
            self._last_err_k = ks[last]
            st.final_error, st.final_error_step = float(err[last]), int(ks[last])
        return len(ks)

    def _flush_psi(self) -> int:
        """Each player's psi per channel, as state changes: in<m> is psi(i, m) held by receiver i
        (0 received / 1 missed), out<m> is what sender j was told about channel (m, j)."""
        rec, p, N = self.rec, self.p, self.N
        known = bool(self._edge_set)
        ins: dict[tuple[int, int], list] = {}
        outs: dict[tuple[int, int], list] = {}
        for j, k, t, pin, pout in self._psi_rows:
            for m in range(1, min(N, len(pin)) + 1):
                if m == j:
                    continue
                if not known or (j, m) in self._edge_set or pin[m - 1] or (j, m) in self._psi_in_state:
                    v = "1" if pin[m - 1] else "0"
                    if self._psi_in_state.get((j, m)) != v:
                        self._psi_in_state[(j, m)] = v
                        ins.setdefault((j, m), []).append((k, t, v))
                if not known or (m, j) in self._edge_set or pout[m - 1] or (m, j) in self._psi_out_state:
                    v = "-1" if pout[m - 1] else "0"
                    if self._psi_out_state.get((m, j)) != v:
                        self._psi_out_state[(m, j)] = v
                        outs.setdefault((m, j), []).append((k, t, v))
        self._psi_rows = []
        rows = 0
        for (i, m), items in ins.items():
            self._state_config(f"{p['psi']}/p{i}/in{m}", ("0", "1"), (UP, DOWN), ("0", "1 (missed)"))
            rec.send_columns(f"{p['psi']}/p{i}/in{m}", indexes=self._idx([x[0] for x in items], [x[1] for x in items]),
                             columns=rr.StateChange.columns(state=[x[2] for x in items]))
            rows += len(items)
        for (i, j), items in outs.items():
            self._state_config(f"{p['psi']}/p{j}/out{i}", ("0", "-1"), ((160, 160, 160), (240, 150, 30)), ("0", "-1 (told jammed)"))
            rec.send_columns(f"{p['psi']}/p{j}/out{i}", indexes=self._idx([x[0] for x in items], [x[1] for x in items]),
                             columns=rr.StateChange.columns(state=[x[2] for x in items]))
            rows += len(items)
        return rows

    def _state_config(self, path: str, values, colors, labels=None) -> None:
        """StateConfiguration must sit on the entity of the StateChange: once per entity."""
        if path in self._configured:
            return
        self._configured.add(path)
        self.rec.log(path, rr.StateConfiguration(values=list(values), labels=list(labels or values),
                                                 colors=_u32(_rgb(c) for c in colors)), static=True)

    def _flush_states(self) -> int:
        # every edge gets a lane from its first step: "up" until the jammer says otherwise
        if self._k_min is not None:
            for e in self._edges:
                if e not in self._lanes_started:
                    self._lanes_started.add(e)
                    first = next((r for r in self._attack_rows if r[0] == e), None)
                    if first is None or first[1] > self._k_min:
                        self._attack_state.setdefault(e, False)
                        self._attack_rows.insert(0, (e, self._k_min, self._t_min, False))
        rows = 0
        for base, pending, labels in ((self.p["attack"], self._attack_rows, ("up", "jammed")),
                                      (self.p["link"], self._link_rows, ("delivered", "jammed"))):
            if not pending:
                continue
            per_edge: dict[tuple[int, int], list] = {}
            for e, k, t, on in pending:
                per_edge.setdefault(e, []).append((k, t, labels[1] if on else labels[0]))
            for (i, j), items in per_edge.items():
                self._state_config(f"{base}/e{i}_{j}", labels, (UP, DOWN))
                self.rec.send_columns(f"{base}/e{i}_{j}", indexes=self._idx([x[0] for x in items], [x[1] for x in items]),
                                      columns=rr.StateChange.columns(state=[x[2] for x in items]))
                rows += len(items)
        self._attack_rows = []
        self._link_rows = []
        return rows

    def _flush_graph(self) -> int:
        """The edges up at the start and after each change of the jammer's schedule."""
        N = self.N or 0
        if not self._edges or not N:
            return 0
        out: list[tuple[int, float, list[tuple[int, int]]]] = []
        state = self._graph_state
        if not self._graph_sent or self._graph_edges_sent != len(self._edges):
            out.append((self._k_min or 0, self._t_min, [e for e in self._edges if not state.get(e, False)]))
            self._graph_sent = True
            self._graph_edges_sent = len(self._edges)
        changes, self._graph_changes = self._graph_changes, []
        for e, k, t, on in sorted(changes, key=lambda c: c[1]):
            state[e] = on
            up = [x for x in self._edges if not state.get(x, False)]
            if out and out[-1][0] == k:
                out[-1] = (k, t, up)
            else:
                out.append((k, t, up))
        if not out:
            return 0
        ks = [r[0] for r in out]
        ts = [r[1] for r in out]
        flat = [(str(j), str(i)) for r in out for (i, j) in r[2]]  # information flows j -> i
        lengths = [len(r[2]) for r in out]
        idx = self._idx(ks, ts)
        self.rec.send_columns(self.p["graph"], indexes=idx,
                              columns=rr.GraphEdges.columns(edges=flat, graph_type=["directed"] * len(flat)).partition(lengths))
        origins, vectors = _arrows(self._edges, _circle(N))
        E = len(self._edges)
        colors = _u32(_rgb(UP) if e in set(r[2]) else _rgb(DOWN) for r in out for e in self._edges)
        self.rec.send_columns(f"{self.p['net']}/edges", indexes=idx,
                              columns=rr.Arrows2D.columns(origins=np.tile(origins, (len(ks), 1)),
                                                          vectors=np.tile(vectors, (len(ks), 1)),
                                                          colors=colors).partition([E] * len(ks)))
        return len(ks)

    def finish(self) -> dict[str, Any]:
        """Final flush, with a closing summary event; returns the stats as a dict."""
        st = self.stats
        if self._pending_err:
            self._event(f"relative error: {len(self._pending_err)} steps lack some player's estimate (not plotted)", "DEBUG")
        if st.rejected.total:
            self._event(f"{st.rejected.total} messages rejected: {dict(st.rejected.counts)}", "WARN")
        if st.late:
            self._event(f"{st.late} late messages in all, as the receivers reported them", "WARN")
        if self.info.ne is None:
            self._event("no NE in the metadata: relative error and NE references not drawn", "WARN")
        self.flush()
        return st.as_dict()


def _short(d: Any, limit: int = 300) -> str:
    try:
        s = json.dumps(d, default=lambda o: f"<{len(o)} bytes>" if isinstance(o, bytes) else str(o), sort_keys=True)
    except Exception:
        s = repr(d)
    return s if len(s) <= limit else s[: limit - 3] + "..."


def _circle(N: int) -> np.ndarray:
    a = np.pi / 2 - 2 * np.pi * np.arange(N) / max(N, 1)
    return np.stack([np.cos(a), -np.sin(a)], axis=1).astype(np.float32)


def _arrows(edges: list[tuple[int, int]], pos: np.ndarray, r: float = 0.12, bend: float = 0.04) -> tuple[np.ndarray, np.ndarray]:
    es = set(edges)
    origins, vectors = [], []
    for i, j in edges:
        a, b = pos[j - 1].astype(np.float64), pos[i - 1].astype(np.float64)  # from sender j to receiver i
        d = b - a
        L = float(np.hypot(*d)) or 1.0
        u = d / L
        off = np.array([-u[1], u[0]]) * (bend if (j, i) in es else 0.0)
        o = a + u * r + off
        v = d - 2 * r * u
        origins.append(o)
        vectors.append(v)
    return np.asarray(origins, np.float32).reshape(-1, 2), np.asarray(vectors, np.float32).reshape(-1, 2)
