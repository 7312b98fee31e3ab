"""The MCAP of a real `nashnet run`, read with the TypeScript MCAP library Foxglove and Lichtblick
use (@mcap/core, under node), every message decoded with its channel's declared encoding and
schema: JSON parsed and validated against the channel's JSON Schema (ajv), chunks decompressed
with fzstd. Zero undecodable channels. (tests/node/check_mcap.mjs; `.ci/run` runs `npm ci` there.)"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest

from nashnet.recorder import mcap_log as ml

from conftest import energy_dict

pytestmark = pytest.mark.net  # real runs, node and rerun as subprocesses

NODE_DIR = os.path.join(os.path.dirname(__file__), "node")
SCRIPT = os.path.join(NODE_DIR, "check_mcap.mjs")


def _node() -> str:
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed (Foxglove's MCAP reader @mcap/core runs under node 18+)")
    missing = [m for m in ("@mcap/core", "ajv", "fzstd") if not os.path.isdir(os.path.join(NODE_DIR, "node_modules", m))]
    if missing:
        pytest.skip(f"npm modules {', '.join(missing)} missing in tests/node: run `npm ci` there (.ci/run does)")
    return node


def _check(node: str, path: str) -> dict:
    p = subprocess.run([node, SCRIPT, path], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """An MCAP file that a real `nashnet run` recorded (attacks on: flags, attack events, logs)."""
    tmp = tmp_path_factory.mktemp("node-run")
    sc = tmp / "energy.json"  # nashnet reads .json scenarios as it reads .toml
    sc.write_text(json.dumps(energy_dict(duration=3.0)))
    p = subprocess.run([sys.executable, "-m", "nashnet", "run", str(sc), "--json", "--out", str(tmp / "runs")],
                       capture_output=True, text=True, timeout=600, start_new_session=True)
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads(p.stdout)
    assert res["ok"], res["problems"]
    return res


def test_every_channel_of_a_recorded_run_decodes_as_foxglove_decodes_it(recorded):
    node = _node()
    path = recorded["mcap"]
    got = _check(node, path)
    assert got["problems"] == []
    assert got["undecodable_channels"] == [], {k: got["channels"][k] for k in got["undecodable_channels"]}
    chans = got["channels"].values()
    assert {c["message_encoding"] for c in chans} == {"json"}
    assert {c["schema_encoding"] for c in chans} == {"jsonschema"}
    assert all(c["invalid"] == 0 for c in chans)
    # what node read is everything in the file, as the Python reader counts it
    info = ml.check(path)
    assert info["intact"], info["problems"]
    assert got["messages"] == info["messages"] + info["derived_messages"] == got["summary_messages"]
    by_schema: dict[str, int] = {}
    for c in chans:
        by_schema[c["schema"]] = by_schema.get(c["schema"], 0) + c["messages"]
    steps = recorded["steps"]
    assert by_schema["nashnet.est"] == 5 * steps and by_schema["nashnet.bundle"] == 5 * steps
    assert by_schema["nashnet.attack"] > 0 and by_schema["nashnet.flag"] > 0
    # every attack event and every report is also a foxglove.Log line
    assert by_schema["foxglove.Log"] == by_schema["nashnet.attack"] + by_schema["nashnet.report"]
    assert got["compression"] == ["zstd"] and got["chunks"] > 0


def test_an_old_msgpack_file_is_what_foxglove_could_not_decode(tmp_path):
    """The check can fail: the format before issue 22 (msgpack channels) is reported undecodable,
    and `nashnet export --encoding json` turns it into one that decodes."""
    node = _node()
    from nashnet.recorder.synthetic import SyntheticRun

    run = SyntheticRun(steps=20)
    old = tmp_path / "old.mcap"
    with ml.McapLogWriter(old, run.metadata(), encoding="msgpack") as w:
        for key, data, t in run.messages():
            w.write(key, data, t)
    got = _check(node, str(old))
    assert got["undecodable_channels"] and len(got["undecodable_channels"]) == len(got["channels"])
    new = tmp_path / "new.mcap"
    p = subprocess.run([sys.executable, "-m", "nashnet", "export", str(old), "--encoding", "json", "-o", str(new)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    got = _check(node, str(new))
    assert got["undecodable_channels"] == [] and got["messages"] >= sum(run_counts(old).values())


def run_counts(path) -> dict:
    return ml.read_log(path).counts
