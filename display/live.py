"""Live Rerun streaming of a run, off the recorder's hot path.

The recorder's writer thread calls :meth:`LiveSink.feed` with each batch it has written (a
list append, nothing more). The sink's own thread wakes every ``interval`` (0.1 s), decodes
what has arrived with :class:`nashnet.display.entities.RunEntities` and sends it as columns
(``send_columns``), so the viewer gets a few large chunks per second instead of one log call
per message. The live view is best-effort: if the sink falls more than ``max_backlog``
messages behind it drops the oldest forwarded-estimate copies (``in/...`` ``est`` messages,
which only feed the "links as observed" lanes and late detection) and says so in its stats;
the MCAP file, written by the recorder regardless, is the record.

Targets (``--rerun``): ``none``; ``spawn`` (start a viewer; needs a screen); ``save [FILE.rrd]``
(the recorder's default: beside the MCAP file);
``connect URL`` (a running viewer or server, e.g. ``rerun+http://127.0.0.1:9876/proxy``).
"""

from __future__ import annotations

import os
import sys

import collections
import threading
import time
from collections.abc import Mapping, Sequence
from typing import Any

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # rerun is imported only when a sink is started (the recorder without --rerun needs none)
    import rerun as rr

__all__ = ["LiveSink", "parse_rerun_spec", "open_recording", "MODES"]

MODES = ("none", "spawn", "save", "connect")


def parse_rerun_spec(spec: str | Sequence[str] | None) -> tuple[str, str | None]:
    """``"spawn"`` / ``["save", "a.rrd"]`` / ``"save=a.rrd"`` / ``"connect URL"`` -> (mode, target)."""
    if spec is None:
        return "none", None
    parts = spec.split() if isinstance(spec, str) else [p for s in spec for p in str(s).split()]
    if len(parts) == 1 and "=" in parts[0]:
        parts = parts[0].split("=", 1)
    if not parts:
        return "none", None
    mode = parts[0]
    if mode not in MODES:
        raise ValueError(f"--rerun: unknown mode {mode!r} (none | spawn | save FILE.rrd | connect URL)")
    if mode in ("none", "spawn"):
        if len(parts) != 1:
            raise ValueError(f"--rerun {mode} takes no argument")
        return mode, None
    if len(parts) > 2:
        raise ValueError(f"--rerun {mode} takes at most one argument")
    if mode == "connect" and len(parts) > 2:
        raise ValueError("--rerun connect takes at most one URL")
    return mode, (parts[1] if len(parts) > 1 else None)


def open_recording(mode: str, target: str | None, blueprint: Any, *, application_id: str = "nashnet",
                   recording_id: str | None = None) -> rr.RecordingStream:
    """A RecordingStream sending to ``mode``/``target`` with ``blueprint`` as the default layout."""
    import rerun as rr

    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    if mode == "none":
        # decode and summarise only: a disabled stream would warn on every kind of call, and
        # one with no sink would buffer everything in memory
        rec.save(os.devnull)
        return rec
    if mode == "save":
        if not target:
            raise ValueError("rerun save needs a file name")
        rec.save(target, default_blueprint=blueprint)
    elif mode == "connect":
        rec.connect_grpc(target, default_blueprint=blueprint)
    elif mode == "spawn":
        rec.spawn(default_blueprint=blueprint)
    elif mode == "stdout":  # `nashnet replay --stdout | rerun -`
        rec.stdout(default_blueprint=blueprint)
    elif mode == "serve":  # a gRPC server and the web viewer on it (rr.script_setup's --serve)
        url = rec.serve_grpc(default_blueprint=blueprint)
        rr.serve_web_viewer(web_port=9090, open_browser=False, connect_to=url)
        print(f"Rerun: serving {url}; web viewer on http://127.0.0.1:9090 (Ctrl-C to stop)", file=sys.stderr)
    else:
        raise ValueError(f"unknown rerun mode {mode!r}")
    return rec


class LiveSink:
    """Batches recorded messages to Rerun from a background thread (see the module docstring)."""

    def __init__(self, mode: str, target: str | None, metadata: Mapping[str, Mapping[str, str]] | None = None, *,
                 run: str | None = None, name: str | None = None, interval: float = 0.1,
                 max_backlog: int = 200_000, application_id: str = "nashnet") -> None:
        from .entities import RunInfo

        self.mode, self.target = mode, target
        self.info = RunInfo.from_metadata(metadata or {})
        if run and not self.info.run:
            self.info.run = run
        self.name = name or self.info.display_name
        self.interval = interval
        self.max_backlog = max_backlog
        self.application_id = application_id
        self._q: collections.deque = collections.deque()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.rec: rr.RecordingStream | None = None
        self.entities: Any = None
        self.batches = 0
        self.messages = 0
        self.dropped = 0
        self.rows = 0
        self.busy_s = 0.0
        self.error: str | None = None
        self._closed = False
        self._stats: dict[str, Any] | None = None

    def start(self) -> LiveSink:
        from .blueprint import default_blueprint
        from .entities import RunEntities

        bp = default_blueprint([(self.name, self.info.n_players or 0)])
        self.rec = open_recording(self.mode, self.target, bp, application_id=self.application_id,
                                  recording_id=self.info.run)
        self.entities = RunEntities(self.rec, self.info, self.name)
        from .entities import send_run_properties

        self.properties = send_run_properties(self.rec, self.name, self.info)
        self.rec.send_recording_name(" ".join(str(v) for v in (self.properties.get("scenario"), self.name,
                                                                 self.info.run) if v))
        self._thread = threading.Thread(target=self._loop, name="nashnet-live-rerun", daemon=True)
        self._thread.start()
        return self

    def feed(self, batch: list) -> None:
        """A batch of (key, bytes, receive_ns), in recording order (called by the writer thread)."""
        self._q.append(batch)

    def _loop(self) -> None:
        while not self._stop.wait(self.interval):
            self._step()
        self._step()

    def _step(self) -> None:
        q = self._q
        if not q:
            return
        t0 = time.perf_counter()
        ents = self.entities
        add = ents.add
        backlog = sum(len(b) for b in q)
        skip_forwarded = backlog > self.max_backlog
        try:
            while q:
                batch = q.popleft()
                for key, data, t in batch:
                    if skip_forwarded and "/in/" in key and b"psi_in" in data:
                        self.dropped += 1
                        continue
                    add(key, data, t)
                self.messages += len(batch)
                self.batches += 1
            self.rows += ents.flush()
        except Exception as e:  # never take the recorder down
            self.error = repr(e)
        self.busy_s += time.perf_counter() - t0

    def close(self, timeout: float = 30.0) -> dict[str, Any]:
        """Send what is left, finish the recording, and return the sink's stats."""
        if self._closed:
            return self._stats or {}
        self._closed = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        run_stats: dict[str, Any] = {}
        if self.entities is not None:
            try:
                run_stats = self.entities.finish()
            except Exception as e:
                self.error = repr(e)
        if self.rec is not None:
            try:
                self.rec.flush(timeout_sec=timeout)
                if self.mode != "none":
                    self.rec.disconnect()
            except Exception as e:
                self.error = repr(e)
        self._stats = {
            "mode": self.mode,
            "target": self.target,
            "messages": self.messages,
            "dropped": self.dropped,
            "batches": self.batches,
            "rows": self.rows,
            "busy_s": round(self.busy_s, 4),
            "error": self.error,
            "relative_error": run_stats.get("relative_error"),
        }
        return self._stats
