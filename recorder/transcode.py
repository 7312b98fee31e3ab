"""The record's encoding: nashnet wire messages (msgpack) to JSON with a JSON Schema, and back.

The wire over Zenoh stays msgpack (docs/protocol.md). The MCAP record is for people and their
tools, and Foxglove, Lichtblick and every MCAP reader decode ``json`` channels with a
``jsonschema`` schema; none of them decodes msgpack. So the recorder writes each message as
JSON, on a channel whose schema is the message kind's (``nashnet.est``, ``nashnet.bundle``, ...,
derived from :data:`nashnet.core.wire.SCHEMA` with its msgpack ``bin`` fields turned into arrays
of numbers, so that a plot of ``nashnet/RUN/out/3.x[0]`` works as is).

The conversion is exact both ways for every message the protocol's encoders produce: the JSON
object keeps the msgpack map's key order, floats print as Python's shortest round-trip repr,
and the bin fields (``x``: little-endian float64, ``psi_in`` / ``psi_out``: int8) are rebuilt
from their arrays, so :func:`to_msgpack` of :func:`to_json` gives back the very bytes that came
over the wire (tests/test_recorder_mcap.py checks it). What cannot be JSON (not msgpack, not a
map of the kind its key carries, non-finite floats) is written on a second channel of the same
topic with the ``nashnet.raw`` schema: the bytes in base64. A ``bin`` value inside a free
``data`` map (a report's trajectory) is ``{"$bytes": base64}``. Replay turns those back into the bytes too, and counts them as it counts every message.

Events also go out as Foxglove's well-known ``foxglove.Log`` (:func:`log_event`) on the
``P/log`` topic, so that Foxglove's Log panel lists the jammer's attacks and the reports.
"""

from __future__ import annotations

import base64
import copy
import json
import struct
from array import array
from typing import Any

import msgpack

from nashnet.core import wire

__all__ = [
    "JSON_ENCODING",
    "MSGPACK_ENCODING",
    "RAW_SCHEMA",
    "LOG_SCHEMA",
    "LOG_TOPIC",
    "kind_of_topic",
    "schema_for",
    "to_json",
    "to_msgpack",
    "raw_json",
    "raw_bytes",
    "log_event",
]

JSON_ENCODING = "json"
MSGPACK_ENCODING = "msgpack"
RAW_SCHEMA = "nashnet.raw"
LOG_SCHEMA = "foxglove.Log"
LOG_TOPIC = "log"  # under the run's prefix: nashnet/RUN/log

# key kind (nashnet/RUN/<kind>/...) -> the record kind it carries (nashnet.core.wire._KEY_KINDS)
_KEY_TO_KIND = {"out": "est", "in": "bundle", "flag": "flag", "jam": "attack", "status": "status",
                "report": "report", "ctl": "start", "tap": "tap"}


def kind_of_topic(topic: str) -> str | None:
    """The record kind a nashnet key carries (``nashnet/r1/out/3`` -> ``est``), or None."""
    parts = topic.split("/", 3)
    if len(parts) < 3:
        return None
    if len(parts) == 4 and parts[2] == LOG_TOPIC:
        return None
    if len(parts) == 3 and parts[2] == LOG_TOPIC:
        return "log"
    return _KEY_TO_KIND.get(parts[2])


# -- schemas -----------------------------------------------------------------------------------

_BIN_AS_ARRAY = {
    "x": {"type": "array", "items": {"type": "number"}, "minItems": 1,
          "description": "x^j(k): the sender's estimate of the whole action profile (float64)"},
    "psi_in": {"type": "array", "items": {"enum": [0, 1]}, "minItems": 1,
               "description": "psi(j, m) as receiver j holds it, m = 1..N (1: step k from m missed)"},
    "psi_out": {"type": "array", "items": {"enum": [0, -1]}, "minItems": 1,
                "description": "-1 where j was told channel (m, j) is jammed, m = 1..N"},
}


def _json_def(kind: str) -> dict:
    d = copy.deepcopy(wire.SCHEMA["$defs"][kind])
    props = d["properties"]
    for name, spec in _BIN_AS_ARRAY.items():
        if name in props:
            props[name] = copy.deepcopy(spec)
    if kind == "bundle":  # the estimates inline (no $ref: Foxglove reads a schema's fields from it)
        props["est"] = dict(props["est"], items=_json_def("est"))
    for name in ("data",):
        if name in props:
            props[name] = {"type": "object",
                           "description": 'free map of plain values; a msgpack bin value is {"$bytes": base64}'}
    return d


_SCHEMAS: dict[str, tuple[str, bytes]] = {}


def schema_for(kind: str) -> tuple[str, bytes]:
    """(schema name, JSON Schema bytes) of the JSON channels of record kind ``kind``, or of
    ``raw`` (:data:`RAW_SCHEMA`) and ``log`` (:data:`LOG_SCHEMA`)."""
    got = _SCHEMAS.get(kind)
    if got is not None:
        return got
    if kind == "raw":
        s = {"title": RAW_SCHEMA, "type": "object", "required": ["base64"], "additionalProperties": False,
             "description": "a message that is not a well-formed nashnet record of its key's kind, byte for byte",
             "properties": {"base64": {"type": "string", "contentEncoding": "base64",
                                       "description": "the message bytes as they arrived"}}}
        name = RAW_SCHEMA
    elif kind == "log":
        s = _LOG_JSONSCHEMA
        name = LOG_SCHEMA
    else:
        s = _json_def(kind)
        s["title"] = name = f"nashnet.{kind}"
        s["$schema"] = "https://json-schema.org/draft/2020-12/schema"
        s["description"] = (f"nashnet wire v{wire.VERSION} '{kind}' record (docs/protocol.md), as JSON; "
                            "the wire carries it as msgpack")
    got = _SCHEMAS[kind] = (name, json.dumps(s, separators=(",", ":"), sort_keys=True).encode())
    return got


# foxglove.Log as Foxglove publishes it (https://docs.foxglove.dev/docs/sdk/schemas/log, the
# jsonschema in foxglove/schemas): level 0 UNKNOWN, 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL
_TIME = {"type": "object", "title": "time", "properties": {"sec": {"type": "integer", "minimum": 0},
                                                           "nsec": {"type": "integer", "minimum": 0,
                                                                    "maximum": 999999999}}}
_LOG_JSONSCHEMA = {
    "title": "foxglove.Log",
    "description": "A log message",
    "$comment": "Generated by https://github.com/foxglove/foxglove-sdk",
    "type": "object",
    "properties": {
        "timestamp": dict(_TIME, description="Timestamp of log message"),
        "level": {"title": "foxglove.LogLevel", "description": "Log level",
                  "oneOf": [{"title": t, "const": i} for i, t in
                            enumerate(("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"))]},
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    },
}


# -- msgpack -> JSON ---------------------------------------------------------------------------

_unpackb = msgpack.unpackb
_dumps = json.JSONEncoder(ensure_ascii=False, allow_nan=False, separators=(",", ":")).encode
_loads = json.loads
_EST_FIELDS = wire.Estimate._FIELDS
_FIELDS = {k: frozenset(c._FIELDS) for k, c in wire.KINDS.items()}


def _est_obj(obj: Any) -> dict | None:
    if type(obj) is not dict or obj.get("kind") != "est" or len(obj) != len(_EST_FIELDS):
        return None
    xb, pin, pout = obj.get("x"), obj.get("psi_in"), obj.get("psi_out")
    if type(xb) is not bytes or type(pin) is not bytes or type(pout) is not bytes or len(xb) & 7 or not xb:
        return None
    out = dict(obj)
    out["x"] = struct.unpack(f"<{len(xb) >> 3}d", xb)
    out["psi_in"] = list(pin)
    out["psi_out"] = array("b", pout).tolist()
    return out


# The estimate's JSON, fast: the recorder writes ~10 of them a step (out/* and inside every
# in/* bundle), and it must not take the cores the run's players need. So the est and bundle
# messages that nashnet itself lays out are read off their bytes (no msgpack decode, no dict),
# and an estimate's JSON is kept by its bytes for a while: a bundle carries its estimates byte
# for byte as they went out on out/*, which the recorder has just converted. Anything the byte
# readers do not recognise exactly (another layout, a non-canonical width, a value the JSON
# could not give back) takes the general path below them, which decides.
try:  # orjson (ryu) prints the same shortest round-trip floats as Python's repr, ~10x faster
    import orjson as _orjson
except ImportError:  # pragma: no cover - a dependency; without it the same JSON, slower
    _orjson = None
_EST_CACHE: dict[bytes, bytes] = {}  # an est message's bytes -> its JSON
_EST_CACHE_MAX = 8192
_SMALL: dict[Any, str] = {}  # run ids and psi vectors: few distinct values
_isfinite = __import__("math").isfinite


def _small(key: Any, make, arg: Any) -> str | None:
    got = _SMALL.get(key, _SMALL)
    if got is _SMALL:
        if len(_SMALL) > 4096:
            _SMALL.clear()
        got = _SMALL[key] = make(arg)
    return got


def _psi_in(b: bytes) -> str | None:
    return "[" + ",".join(map(str, b)) + "]" if not b.translate(None, b"\x00\x01") and b else None


def _psi_out(b: bytes) -> str | None:
    return "[" + ",".join(map(str, array("b", b))) + "]" if not b.translate(None, b"\x00\xff") and b else None


def _floats(xb: bytes) -> bytes | None:
    """The JSON array of the little-endian float64s in ``xb``, or None (empty, ragged, non-finite)."""
    n = len(xb) >> 3
    if not n or len(xb) & 7:
        return None
    xs = struct.unpack(f"<{n}d", xb)
    if _orjson is not None:
        out = _orjson.dumps(xs)  # NaN and infinities would print as null: none may pass
        return None if b"null" in out else out
    if not all(map(_isfinite, xs)):
        return None
    return ("[" + ",".join(map(repr, xs)) + "]").encode()


# Byte-level readers. Every value is checked to be in msgpack's shortest form for its type, so
# that the JSON (packed again by to_msgpack) gives back these very bytes.
_U16, _U32, _U64 = (struct.Struct(f">{c}").unpack_from for c in "HIQ")
_F64 = struct.Struct(">d").unpack_from
_RUN_JSON: dict[bytes, bytes] = {}  # a run id's msgpack bytes -> its JSON string


def _run_at(data: bytes, p: int) -> tuple[bytes, int] | None:
    """(the run id as JSON, the offset after it) of the msgpack str at ``p``."""
    h = data[p]
    if 0xA0 <= h <= 0xBF:
        end = p + 1 + (h & 0x1F)
    elif h == 0xD9 and data[p + 1] >= 32:
        end = p + 2 + data[p + 1]
    else:
        return None
    raw = data[p:end]
    got = _RUN_JSON.get(raw)
    if got is None:
        try:
            got = _dumps(_unpackb(raw)).encode()
        except Exception:  # bad UTF-8, short
            return None
        if len(_RUN_JSON) < 256:
            _RUN_JSON[raw] = got
    return got, end


def _uint_at(data: bytes, p: int) -> tuple[int, int] | None:
    """(value, offset after) of the non-negative msgpack int at ``p``, in its shortest form."""
    c = data[p]
    if c <= 0x7F:
        return c, p + 1
    if c == 0xCC and data[p + 1] > 0x7F:
        return data[p + 1], p + 2
    if c == 0xCD and (k := _U16(data, p + 1)[0]) > 0xFF:
        return k, p + 3
    if c == 0xCE and (k := _U32(data, p + 1)[0]) > 0xFFFF:
        return k, p + 5
    if c == 0xCF and (k := _U64(data, p + 1)[0]) > 0xFFFFFFFF:
        return k, p + 9
    return None


def _head_at(data: bytes, p: int, who: bytes) -> tuple | None:
    """(run JSON, stamp, the ``who`` index, k, offset after k) of the fields every est and bundle
    start with after their map header and kind: run, stamp (a clock's: beyond 32 bits), ``who``
    (``from`` or ``to``, a player index: a fixint), k."""
    got = _run_at(data, p)
    if got is None:
        return None
    runj, p = got
    if data[p:p + 7] != b"\xa5stamp\xcf":
        return None
    st = _U64(data, p + 7)[0]
    q = p + 15 + len(who)
    if st <= 0xFFFFFFFF or data[p + 15:q] != who:
        return None
    idx = data[q]
    if idx > 0x7F or data[q + 1:q + 3] != b"\xa1k":
        return None
    got = _uint_at(data, q + 3)
    if got is None:
        return None
    return runj, st, idx, got[0], got[1]


_EST_HEAD = b"\x8a\xa1v\x01\xa4kind\xa3est\xa3run"
_EST_MID = b'","stamp":'


def _est_fast(data: bytes) -> bytes | None:
    """The JSON of an est message as :meth:`wire.Estimate.encode` lays it out, read off its
    bytes, or None (then the general path decides)."""
    try:
        if not data.startswith(_EST_HEAD):
            return None
        got = _head_at(data, 17, b"\xa4from")
        if got is None:
            return None
        runj, st, src, k, p = got
        if data[p:p + 3] != b"\xa1t\xcb":
            return None
        t = _F64(data, p + 3)[0]
        if not _isfinite(t) or data[p + 11:p + 14] != b"\xa1x\xc4":
            return None
        p += 14
        xb = data[p + 1:p + 1 + data[p]]
        p += 1 + data[p]
        if data[p:p + 8] != b"\xa6psi_in\xc4":
            return None
        q = p + 9 + data[p + 8]
        pin = data[p + 9:q]
        if data[q:q + 9] != b"\xa7psi_out\xc4":
            return None
        end = q + 10 + data[q + 9]
        pout = data[q + 10:end]
        if end != len(data) or len(pin) != data[p + 8] or len(pout) != data[q + 9]:
            return None
    except (IndexError, struct.error):  # short
        return None
    xs = _floats(xb)
    spin, spout = _small((0, pin), _psi_in, pin), _small((1, pout), _psi_out, pout)
    if xs is None or spin is None or spout is None:
        return None
    return b'{"v":1,"kind":"est","run":%s,"stamp":%d,"from":%d,"k":%d,"t":%s,"x":%s,"psi_in":%s,"psi_out":%s}' % (
        runj, st, src, k, repr(t).encode(), xs, spin.encode(), spout.encode())


def _est_str(obj: Any) -> bytes | None:
    """A decoded est map's JSON, or None when it is not the protocol's est map (any doubt: None)."""
    if type(obj) is not dict or list(obj) != _EST_ORDER or obj["kind"] != "est":
        return None
    v, run, st, src, k, t, xb = obj["v"], obj["run"], obj["stamp"], obj["from"], obj["k"], obj["t"], obj["x"]
    if (type(v) is not int or type(run) is not str or type(st) is not int or not 0 <= st < 1 << 64
            or type(src) is not int or type(k) is not int or type(t) is not float or not _isfinite(t)
            or type(xb) is not bytes):
        return None
    pin, pout = obj["psi_in"], obj["psi_out"]
    if type(pin) is not bytes or type(pout) is not bytes:
        return None
    xs = _floats(xb)
    spin, spout = _small((0, pin), _psi_in, pin), _small((1, pout), _psi_out, pout)
    if xs is None or spin is None or spout is None:
        return None
    try:
        return b'{"v":%d,"kind":"est","run":%s,"stamp":%d,"from":%d,"k":%d,"t":%s,"x":%s,"psi_in":%s,"psi_out":%s}' % (
            v, _dumps(run).encode(), st, src, k, repr(t).encode(), xs, spin.encode(), spout.encode())
    except (TypeError, ValueError):
        return None


_EST_ORDER = list(wire.Estimate._FIELDS)


def _est_bytes(data: bytes, obj: Any = None) -> bytes | None:
    """The JSON of an est message's bytes, through the cache (keyed by the bytes: exact)."""
    got = _EST_CACHE.get(data)
    if got is None:
        got = _est_fast(data)
        if got is None:
            if obj is None:  # bytes off the wire, in a layout of their own: kept only if exact
                try:
                    got = _est_str(_unpackb(data))
                    if got is not None and to_msgpack("est", got) != data:
                        got = None
                except Exception:
                    return None
            else:  # the bytes are _packb(obj): msgpack's own shortest form
                got = _est_str(obj)
        if got is not None:
            if len(_EST_CACHE) >= _EST_CACHE_MAX:
                _EST_CACHE.clear()
            _EST_CACHE[data] = got
    return got


_BUNDLE_ORDER = ["v", "kind", "run", "stamp", "to", "k", "jam", "est"]
_BUNDLE_ORDER_ATK = ["v", "kind", "run", "stamp", "to", "k", "atk", "jam", "est"]  # global switching
_BUNDLE_HEAD = b"\xa1v\x01\xa4kind\xa6bundle\xa3run"  # after the map header (8 entries, 9 with atk)
_ATK_JSON = {None: b"", True: b'"atk":true,', False: b'"atk":false,'}
_EST_KEY = b"\xa3est"
_PSI_OUT = b"\xa7psi_out\xc4"  # an est map's last key, then its bin8 value


def _bundle_fast(data: bytes) -> tuple | None:
    """(run JSON, stamp, to, k, atk, jam, offset of the first estimate, number of estimates)
    of a bundle as :meth:`wire.Bundle.assemble` lays it out, read off the bytes, or None."""
    try:
        head = data[0]
        if head not in (0x88, 0x89) or data[1:20] != _BUNDLE_HEAD:
            return None
        got = _head_at(data, 20, b"\xa2to")
        if got is None:
            return None
        runj, st, to, k, p = got
        atk = None
        if data[p:p + 4] == b"\xa3atk" and data[p + 4] in (0xC2, 0xC3):
            atk, p = data[p + 4] == 0xC3, p + 5
        if head != (0x88 if atk is None else 0x89):
            return None
        if data[p:p + 4] != b"\xa3jam" or not 0x90 <= data[p + 4] <= 0x9F:
            return None
        nj = data[p + 4] & 0x0F
        jam = data[p + 5:p + 5 + nj]
        p += 5 + nj
        if len(jam) != nj or max(jam, default=0) > 0x7F or data[p:p + 4] != _EST_KEY or not 0x90 <= data[p + 4] <= 0x9F:
            return None
        return runj, st, to, k, atk, jam, p + 5, data[p + 4] & 0x0F
    except (IndexError, struct.error):
        return None


def _bundle_str(data: bytes) -> bytes | None:
    """A bundle's JSON without decoding its estimates again: a bundle carries them byte for
    byte as they went out on out/* (:meth:`nashnet.core.wire.Bundle.assemble`), where the
    recorder has just converted them. The head is read off the bytes (:func:`_bundle_fast`);
    each item must be a cached estimate's bytes, the items back to back up to the end:
    anything else (None) takes the general path."""
    fast = _bundle_fast(data)
    if fast is None:
        return None
    runj, st, to, k, atk, jam, pos, n = fast
    end = len(data)
    parts = []
    get = _EST_CACHE.get
    find = data.find
    for _ in range(n):
        j = find(_PSI_OUT, pos)
        if j < 0 or j + 10 > end:
            return None
        stop = j + 10 + data[j + 9]
        got = get(data[pos:stop])
        if got is None:
            return None
        parts.append(got)
        pos = stop
    if pos != end:
        return None
    return b'{"v":1,"kind":"bundle","run":%s,"stamp":%d,"to":%d,"k":%d,%s"jam":[%s],"est":[%s]}' % (
        runj, st, to, k, _ATK_JSON[atk], b",".join(b"%d" % j for j in jam), b",".join(parts))


class _NotJson(Exception):
    pass


_BYTES = "$bytes"  # a bin value inside a free data map, as JSON: {"$bytes": base64}
_INF = (float("inf"), float("-inf"))


def _data_json(v: Any, depth: int = 0) -> Any:
    """A free ``data`` value as JSON: bin values as ``{"$bytes": base64}`` (the reports' float64
    trajectories); a non-finite float, a non-str key, or a map that already looks like such a
    bin value raises :class:`_NotJson` (the message is then written raw, byte for byte)."""
    t = type(v)
    if t is dict:
        if depth > 32 or (len(v) == 1 and _BYTES in v):
            raise _NotJson
        out = {}
        for k, x in v.items():
            if type(k) is not str:
                raise _NotJson
            out[k] = _data_json(x, depth + 1)
        return out
    if t is list:
        if depth > 32:
            raise _NotJson
        return [_data_json(x, depth + 1) for x in v]
    if t is bytes:
        return {_BYTES: base64.b64encode(v).decode()}
    if t is float:
        if v != v or v in _INF:
            raise _NotJson
        return v
    if v is None or t in (bool, int, str):
        return v
    raise _NotJson


def _data_wire(v: Any) -> Any:
    t = type(v)
    if t is dict:
        if len(v) == 1 and type(v.get(_BYTES)) is str:
            return base64.b64decode(v[_BYTES])
        return {k: _data_wire(x) for k, x in v.items()}
    if t is list:
        return [_data_wire(x) for x in v]
    return v


def to_json(kind: str | None, data: bytes) -> bytes | None:
    """The JSON of wire message ``data`` for a channel of record kind ``kind``, or None when it
    is not a well-formed record of that kind (write it with :func:`raw_json` then)."""
    if kind == "est":
        got = _est_bytes(data)
        if got is not None:
            return got
    elif kind == "bundle":
        got = _bundle_str(data)
        if got is not None:
            return got
    try:
        obj = _unpackb(data)
    except Exception:
        return None
    if kind == "bundle" and type(obj) is dict and type(obj.get("est")) is list:
        for e in obj["est"]:  # bundles whose estimates were not seen on out/* (yet): cache them
            if type(e) is dict:
                _est_bytes(_packb(e), e)
    if type(obj) is not dict or obj.get("kind") != kind:
        return None
    if obj.keys() != _FIELDS.get(kind) and not (  # a bundle's optional atk (global switching)
            kind == "bundle" and obj.keys() == _FIELDS["bundle"] | {"atk"} and type(obj["atk"]) is bool):
        return None
    if kind == "est":
        obj = _est_obj(obj)
        if obj is None:
            return None
    elif kind == "bundle":
        items = obj.get("est")
        if type(items) is not list:
            return None
        conv = [_est_obj(e) for e in items]
        if any(e is None for e in conv):
            return None
        obj["est"] = conv
    elif kind == "tap":
        return None  # the recorder writes a tap's items, never the tap
    elif "data" in obj:
        try:
            obj["data"] = _data_json(obj["data"])
        except _NotJson:
            return None
    st = obj.get("stamp")
    if type(st) is not int or st < 0 or st >= 1 << 64:
        return None
    try:
        js = _dumps(obj).encode()
    except (ValueError, TypeError):  # a non-finite float outside data, a bin value elsewhere
        return None
    # msgpack reads more forms than it writes (an int in a wider form than it needs, a float32):
    # JSON that would not give back these very bytes is no record of them
    try:
        return js if to_msgpack(kind, js) == data else None
    except Exception:
        return None


def raw_json(data: bytes) -> bytes:
    return b'{"base64":"' + base64.b64encode(data) + b'"}'


def raw_bytes(js: bytes) -> bytes:
    return base64.b64decode(_loads(js)["base64"])


# -- JSON -> msgpack ---------------------------------------------------------------------------

_packb = msgpack.packb


def _est_wire(obj: dict) -> dict:
    x = obj["x"]
    obj["x"] = struct.pack(f"<{len(x)}d", *x)
    obj["psi_in"] = bytes(obj["psi_in"])
    obj["psi_out"] = array("b", obj["psi_out"]).tobytes()
    return obj


def to_msgpack(kind: str | None, js: bytes) -> bytes:
    """The wire bytes of a JSON record written by :func:`to_json` (the inverse)."""
    obj = _loads(js)
    if kind == "est":
        _est_wire(obj)
    elif kind == "bundle":
        obj["est"] = [_est_wire(e) for e in obj["est"]]
    elif "data" in obj:
        obj["data"] = _data_wire(obj["data"])
    return _packb(obj)


# -- events as foxglove.Log --------------------------------------------------------------------

EVENT_KINDS = frozenset({"attack", "report"})  # record kinds also written as foxglove.Log on P/log


def log_event(topic: str, data: bytes, log_time: int) -> bytes | None:
    """A ``foxglove.Log`` message (JSON) for an attack or a report, or None for other messages."""
    kind = kind_of_topic(topic)
    if kind not in EVENT_KINDS:
        return None
    try:
        obj = _unpackb(data)
    except Exception:
        return None
    if type(obj) is not dict:
        return None
    if kind == "attack":
        edge = obj.get("edge")
        if not (type(edge) is list and len(edge) == 2):
            return None
        verb = "jammed" if obj.get("on") else "restored"
        msg = f"edge [{edge[0]}, {edge[1]}] (player {edge[0]} hears {edge[1]}) {verb} from step {obj.get('k')}, t = {obj.get('t')}"
        level, name = (3 if obj.get("on") else 2), "jammer"
    else:
        d = obj.get("data") if type(obj.get("data")) is dict else {}
        name = str(obj.get("from", "?"))
        facts = ", ".join(f"{k} {d[k]}" for k in ("steps", "relative_error", "total") if k in d and not isinstance(d[k], (dict, list)))
        msg = f"{name} reported" + (f": {facts}" if facts else "")
        level = 2
    t = obj.get("stamp") if type(obj.get("stamp")) is int else log_time
    return _dumps({"timestamp": {"sec": t // 1_000_000_000, "nsec": t % 1_000_000_000}, "level": level,
                   "message": msg, "name": name, "file": topic, "line": 0}).encode()
