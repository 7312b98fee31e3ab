"""A live Foxglove view of a run: a Foxglove WebSocket server (``foxglove-sdk``, the
``foxglove.websocket.v1`` protocol) in the recorder, publishing the channels the MCAP holds.

``nashnet run --foxglove [PORT]`` / ``nashnet demo --foxglove [PORT]`` (default port 8765, on
127.0.0.1; ``nashnet recorder --foxglove-host`` for another interface). In Foxglove or
Lichtblick: *Open connection* -> *Foxglove WebSocket* -> ``ws://127.0.0.1:8765``.

Each topic of the run (``nashnet/RUN/out/3``, ...) is advertised on its first message with the
same JSON Schema and JSON message as in the MCAP (:mod:`nashnet.recorder.transcode`), and
``nashnet/RUN/log`` with ``foxglove.Log``. The recorder's writer thread hands every batch to
:meth:`FoxgloveSink.feed`; a message is converted and sent only while some client subscribes to
its channel, so an unwatched server costs a dictionary lookup a message. A slow client loses
the oldest messages (the SDK's per-client backlog), never slows the run.

``foxglove-sdk`` is an optional dependency (``pip install 'nashnet[foxglove]'``): only this view
needs it.
"""
from __future__ import annotations

import time
from collections.abc import Iterable
from typing import Any

from nashnet.recorder import transcode

__all__ = ["FoxgloveSink", "DEFAULT_PORT", "available"]

DEFAULT_PORT = 8765


def available() -> str | None:
    """None if foxglove-sdk imports, else what to install."""
    try:
        import foxglove  # noqa: F401
    except ImportError:
        return "the live Foxglove view needs foxglove-sdk: pip install 'nashnet[foxglove]' (or foxglove-sdk)"
    return None


class FoxgloveSink:
    """Publishes recorded messages to Foxglove WebSocket clients (see the module docstring)."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1", *, run: str | None = None,
                 name: str | None = None) -> None:
        import foxglove

        self._fg = foxglove
        self.ctx = foxglove.Context()
        self.run = run
        self.server = foxglove.start_server(name=name or f"nashnet {run or ''}".strip(), host=host, port=port,
                                            context=self.ctx)
        self.host, self.port = host, self.server.port
        self._channels: dict[str, Any] = {}  # topic -> (channel, kind)
        self._log: Any = None
        self.messages = 0  # sent to at least one subscriber
        self.seen = 0
        self.busy_s = 0.0
        self.closed = False
        self.error: str | None = None  # the last exception feed raised (the recorder catches it)

    def _channel(self, topic: str) -> tuple[Any, str | None]:
        got = self._channels.get(topic)
        if got is None:
            kind = transcode.kind_of_topic(topic)
            name, data = transcode.schema_for(kind if kind not in (None, "tap") else "raw")
            ch = self._fg.Channel(topic, schema=self._fg.Schema(name=name, encoding="jsonschema", data=data),
                                  message_encoding=transcode.JSON_ENCODING, context=self.ctx)
            got = self._channels[topic] = (ch, kind)
        return got

    def feed(self, batch: Iterable[tuple[str, bytes, int]]) -> None:
        """(topic, wire bytes, log time ns) as the recorder wrote them."""
        t0 = time.perf_counter()
        get = self._channels.get
        for topic, data, t in batch:
            self.seen += 1
            got = get(topic)
            if got is None:
                got = self._channel(topic)
            ch, kind = got
            if kind in ("attack", "report"):
                self._event(topic, data, t)
            if not ch.has_sinks():
                continue
            js = transcode.to_json(kind, data) if kind is not None else None
            ch.log(js if js is not None else transcode.raw_json(data), log_time=t)
            self.messages += 1
        self.busy_s += time.perf_counter() - t0

    def _event(self, topic: str, data: bytes, t: int) -> None:
        ev = transcode.log_event(topic, data, t)
        if ev is None:
            return
        if self._log is None:
            name, sch = transcode.schema_for("log")
            self._log = self._fg.Channel("/".join(topic.split("/", 2)[:2] + [transcode.LOG_TOPIC]),
                                         schema=self._fg.Schema(name=name, encoding="jsonschema", data=sch),
                                         message_encoding=transcode.JSON_ENCODING, context=self.ctx)
        if self._log.has_sinks():
            self._log.log(ev, log_time=t)

    def stats(self) -> dict[str, Any]:
        return {"url": f"ws://{self.host}:{self.port}", "channels": len(self._channels) + (self._log is not None),
                "messages_sent": self.messages, "messages_seen": self.seen, "busy_s": round(self.busy_s, 3), "error": self.error}

    def close(self) -> dict[str, Any]:
        if not self.closed:
            self.closed = True
            try:
                self.server.stop()
            except Exception:
                pass
        return self.stats()
