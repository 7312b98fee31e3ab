"""`nashnet run --foxglove PORT`: a live Foxglove WebSocket server (foxglove-sdk) in the recorder.
A real client, Foxglove's @foxglove/ws-protocol under node, connects while the run goes on
(foxglove-sdk accepts the subprotocol foxglove.sdk.v1, which is foxglove.websocket.v1 renamed:
the client offers both, as Lichtblick does since 2025-12; one offering only the old name is refused), sees the channels advertised with their JSON Schemas, subscribes
to a player's estimates and receives them as binary message data that parses and validates."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest

from nashnet.core import wire
from nashnet.recorder.mcap_log import read_log
from nashnet.runtime.zconf import free_ports

from conftest import energy_dict

pytestmark = pytest.mark.net  # real runs, node and rerun as subprocesses

NODE_DIR = os.path.join(os.path.dirname(__file__), "node")


def _node() -> str:
    pytest.importorskip("foxglove", reason="foxglove-sdk is not installed (pip install 'nashnet[foxglove]')")
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed (the client is Foxglove's @foxglove/ws-protocol, under node 18+)")
    missing = [m for m in ("@foxglove/ws-protocol", "ws", "ajv")
               if not os.path.isdir(os.path.join(NODE_DIR, "node_modules", m))]
    if missing:
        pytest.skip(f"npm modules {', '.join(missing)} missing in tests/node: run `npm ci` there (.ci/run does)")
    return node


def test_a_foxglove_client_subscribes_to_a_live_run_and_receives_estimates(tmp_path):
    node = _node()
    (port,) = free_ports(1)
    sc = tmp_path / "energy.json"
    sc.write_text(json.dumps(energy_dict(duration=100.0)))  # 10,000 steps: seconds for the client to join
    run = subprocess.Popen([sys.executable, "-m", "nashnet", "run", str(sc), "--json", "--out", str(tmp_path / "runs"),
                            "--foxglove", str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           start_new_session=True)
    script = os.path.join(NODE_DIR, "foxglove_client.mjs")
    url = f"ws://127.0.0.1:{port}"
    try:  # both clients at once, while the run goes on
        old_p = subprocess.Popen([node, script, url, "/out/1$", "1", "20"], stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True, env=dict(os.environ, SUBPROTOCOLS="foxglove.websocket.v1"))
        client = subprocess.run([node, script, url, "/out/1$", "30", "240"], capture_output=True, text=True, timeout=300)
        old_out, _ = old_p.communicate(timeout=120)
        old = subprocess.CompletedProcess(old_p.args, old_p.returncode, old_out, "")
        out, err = run.communicate(timeout=600)
    finally:
        for p in (run, old_p):
            if p.poll() is None:
                os.killpg(p.pid, 9) if p is run else p.kill()
                p.wait()
    assert client.returncode == 0, (client.stdout[-2000:], client.stderr[-2000:])
    refused = json.loads(old.stdout)  # only the old name: the handshake fails (HTTP 400), nothing arrives
    assert old.returncode == 1 and refused["subprotocol"] is None and refused["received"] == 0
    # any of its errors (its last may be ECONNREFUSED: it retries until its deadline, and a fast
    # run has ended by then)
    assert any("400" in e for e in refused.get("errors", [])), refused
    got = json.loads(client.stdout)
    assert got["subprotocol"] == "foxglove.sdk.v1"
    assert run.returncode == 0, err[-3000:]
    res = json.loads(out)
    assert res["ok"], res["problems"]
    prefix = f"nashnet/{res['run']}"
    topics = {a["topic"]: a for a in got["advertised"]}
    assert got["subscribed"] == [f"{prefix}/out/1"]
    assert topics[f"{prefix}/out/1"]["encoding"] == "json"
    assert topics[f"{prefix}/out/1"]["schemaName"] == "nashnet.est"
    assert {a["schemaEncoding"] for a in got["advertised"]} == {"jsonschema"}
    # the estimates arrived, whole and valid, in step order, from the player subscribed to
    assert got["received"] >= 30 and got["invalid"] == 0, got["first_error"]
    ks = [m["k"] for m in got["messages"]]
    assert all(m["kind"] == "est" and len(m["x"]) == 5 for m in got["messages"])
    assert ks == sorted(ks) and len(set(ks)) == len(ks)
    # the recorder says what it served, in its report (which its MCAP holds)
    log = read_log(res["mcap"])
    (rep,) = [wire.decode(m.data) for m in log.messages if m.topic == f"{prefix}/report/recorder"]
    fox = rep.data["foxglove"]
    assert fox["url"] == f"ws://127.0.0.1:{port}" and fox["messages_sent"] >= 30


def test_foxglove_flag_errors_are_one_line(tmp_path):
    sc = tmp_path / "energy.json"
    sc.write_text(json.dumps(energy_dict(duration=1.0)))
    p = subprocess.run([sys.executable, "-m", "nashnet", "run", str(sc), "--no-record", "--foxglove", "8765"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stderr.strip().count("\n") == 0
    assert "--foxglove" in p.stderr and "--no-record" in p.stderr
