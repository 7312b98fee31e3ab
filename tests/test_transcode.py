"""The MCAP's JSON of a bundle, with and without the optional ``atk`` (global switching): the
JSON gives back the wire bytes exactly, on the fast path (a run seen before) and the general one."""
from __future__ import annotations

import json

import numpy as np
import pytest

from nashnet.core import wire
from nashnet.recorder import transcode


def _bundle(run: str, k: int, atk):
    est = [wire.Estimate(run=run, src=j, k=k, t=k * 0.01, x=np.array([1.5 * j, -2.0]),
                         psi_in=bytes(4), psi_out=bytes(4)).encode() for j in (1, 3)]
    return wire.Bundle.assemble(run, 2, k, est, [4], stamp=1_800_000_000_000_000_000 + k, atk=atk), est


@pytest.mark.parametrize("atk", [None, True, False])
def test_a_bundle_round_trips_through_json_with_or_without_atk(atk):
    run = f"tc-{atk}"
    for k in (0, 1, 300, 70_000):  # the first takes the general path, the others the fast one
        data, est = _bundle(run, k, atk)
        for e in est:  # the recorder has converted the estimates on out/* first
            assert transcode.to_json("est", e) is not None
        js = transcode.to_json("bundle", data)
        assert js is not None, (atk, k)
        obj = json.loads(js)
        assert obj.get("atk") == atk and obj["k"] == k and obj["jam"] == [4]
        assert ("atk" in obj) == (atk is not None)
        assert transcode.to_msgpack("bundle", js) == data
        assert wire.decode(data).atk == atk


def test_a_bundle_with_a_bad_atk_is_not_json():
    run = "tc-bad"
    data, est = _bundle(run, 5, True)
    bad = data.replace(b"\xa3atk\xc3", b"\xa3atk\x01")  # atk = 1, not a bool
    assert transcode.to_json("bundle", bad) is None
