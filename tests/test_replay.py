"""Replay: MCAP -> .rrd, checked with `rerun rrd verify` and read back with rerun.chunk.RrdReader.

Rerun is kept inside a temporary HOME (analytics disabled there), nothing is spawned, and the
module checks that no Rerun viewer/server process is left behind.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from nashnet.recorder import mcap_log as ml
from nashnet.display.entities import paths
from nashnet.display.replay import replay
from nashnet.recorder.synthetic import SyntheticRun, write_synthetic_mcap

PY = sys.executable
RERUN = os.path.join(os.path.dirname(PY), "rerun")


@pytest.fixture
def rerun_home(rerun_env, monkeypatch):
    """The same temporary HOME for Rerun used inside this process."""
    for k in ("HOME", "XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        monkeypatch.setenv(k, rerun_env[k])
    return rerun_env


def _verify(rrd, env) -> None:
    r = subprocess.run([RERUN, "rrd", "verify", str(rrd)], env=env, capture_output=True, text=True, timeout=120,
                       start_new_session=True)
    assert r.returncode == 0, r.stdout + r.stderr


def _entities(rrd) -> dict[str, list]:
    from rerun.chunk import RrdReader

    out: dict[str, list] = {}
    for c in RrdReader(str(rrd)).stream().to_chunks():
        out.setdefault(c.entity_path, []).append(c)
    return out


def _rows(chunks, column: str):
    """(step, values) of every temporal row of ``column`` in these chunks, sorted by step."""
    rows = []
    for c in chunks:
        if c.is_static:
            continue
        rb = c.to_record_batch()
        if column not in rb.schema.names:
            continue
        steps = rb.column("step").to_pylist()
        vals = rb.column(column).to_pylist()
        rows += [(s, v) for s, v in zip(steps, vals) if v is not None]
    return sorted(rows, key=lambda r: r[0])


@pytest.mark.net
def test_replay_cli_to_rrd_verified_and_read_back(tmp_path, rerun_env):
    mcap = tmp_path / "run.mcap"
    run, counts = write_synthetic_mcap(str(mcap), SyntheticRun(steps=150))
    rrd = tmp_path / "run.rrd"
    r = subprocess.run([PY, "-m", "nashnet.display.replay", str(mcap), "--save", str(rrd), "--json"], env=rerun_env,
                       capture_output=True, text=True, timeout=120, start_new_session=True)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)  # exactly one JSON object
    assert res["rrd"] == str(rrd) and len(res["runs"]) == 1
    summary = res["runs"][0]
    assert summary["name"] == "resilient" and summary["closed_cleanly"]
    assert summary["messages"] == sum(counts.values())
    assert summary["rejected"]["total"] == 0 and summary["late"] == 0
    _verify(rrd, rerun_env)

    ents = _entities(rrd)
    p = paths("resilient")
    final = run.final_estimates()
    for j in range(1, run.N + 1):
        est = _rows(ents[f"{p['estimates']}/p{j}"], "Scalars:scalars")
        assert [s for s, _ in est] == list(range(run.steps))  # one value per recorded step
        assert all(len(v) == run.N for _, v in est)
        np.testing.assert_array_equal(est[-1][1], final[j])  # ends at the player's final estimate
        act = _rows(ents[f"{p['actions']}/p{j}"], "Scalars:scalars")
        assert len(act) == run.steps and act[-1][1] == [final[j][j - 1]]
    # the NE as a reference from the first to the last step
    ne = _rows(ents[p["ne"]], "Scalars:scalars")
    assert [s for s, _ in ne] == [0, run.steps - 1] and all(np.allclose(v, run.ne) for _, v in ne)
    # relative error at every step (all N estimates present), matching a direct computation
    err = _rows(ents[p["error_relative"]], "Scalars:scalars")
    assert len(err) == run.steps
    X = np.concatenate([final[j] for j in range(1, run.N + 1)])
    ref = np.tile(run.ne, run.N)
    assert err[-1][1][0] == pytest.approx(np.linalg.norm(X - ref) / np.linalg.norm(ref))
    assert summary["relative_error"] == pytest.approx(err[-1][1][0])
    lg = _rows(ents[p["error_log10"]], "Scalars:scalars")
    assert lg[-1][1][0] == pytest.approx(np.log10(err[-1][1][0]))
    # the attack timeline of edge [2, 1]: jammed from step 50, up again from 80; every edge has a lane
    att = _rows(ents[f"{p['attack']}/e2_1"], "StateChange:state")
    assert att == [(0, ["up"]), (50, ["jammed"]), (80, ["up"])]
    for i, j in run.edges:
        assert _rows(ents[f"{p['attack']}/e{i}_{j}"], "StateChange:state")[0] == (0, ["up"])
    link = _rows(ents[f"{p['link']}/e2_1"], "StateChange:state")
    assert link == [(0, ["delivered"]), (50, ["jammed"]), (80, ["delivered"])]
    psi = _rows(ents[f"{p['psi']}/p2/in1"], "StateChange:state")
    assert psi == [(0, ["0"]), (50, ["1"]), (80, ["0"])]
    # the digraph: all 6 edges up at first, 5 while [2, 1] is jammed
    graph = _rows(ents[p["graph"]], "GraphEdges:edges")
    assert [(s, len(e)) for s, e in graph][:3] == [(0, 6), (50, 5), (80, 6)]
    # events: start, attacks on/off, end
    texts = [v[0] for _, v in _rows(ents[p["events"]], "TextLog:text")]
    assert texts[0].startswith("start")
    assert sum(t.startswith("attack ON") for t in texts) == 2 and sum(t.startswith("attack off") for t in texts) == 2
    assert any(t.startswith("end: report from jammer") for t in texts)


@pytest.mark.net
def test_replay_two_runs_overlays_their_errors(tmp_path, rerun_home):
    a, b = tmp_path / "res.mcap", tmp_path / "base.mcap"
    write_synthetic_mcap(str(a), SyntheticRun(steps=80, kind="resilient"))
    write_synthetic_mcap(str(b), SyntheticRun(steps=60, kind="baseline", rate=1.0))
    rrd = tmp_path / "both.rrd"
    res = replay([a, b], save=rrd)
    assert [r.name for r in res.runs] == ["resilient", "baseline"]
    _verify(rrd, rerun_home)
    ents = _entities(rrd)
    assert len(_rows(ents["/error/resilient/log10"], "Scalars:scalars")) == 80
    assert len(_rows(ents["/error/baseline/log10"], "Scalars:scalars")) == 60
    # and the blueprint is in the file
    from rerun.chunk import RrdReader

    assert RrdReader(str(rrd)).blueprints()


@pytest.mark.net
def test_replay_of_a_truncated_file_says_what_it_recovered(tmp_path, rerun_home):
    full = tmp_path / "full.mcap"
    run = SyntheticRun(steps=300)
    w = ml.McapLogWriter(full, run.metadata(), chunk_size=8 * 1024)
    for key, data, t in run.messages():
        w.write(key, data, t)
    w.flush()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[: int(os.path.getsize(full) * 0.6)])
    w.close()
    rrd = tmp_path / "cut.rrd"
    r = subprocess.run([PY, "-m", "nashnet.display.replay", str(cut), "--save", str(rrd)], env=rerun_home,
                       capture_output=True, text=True, timeout=120, start_new_session=True)
    assert r.returncode == 3, r.stderr  # the .rrd is written, but messages were lost: not a success
    assert "messages were lost" in r.stderr
    assert "NOT closed cleanly: recovered" in r.stdout
    recovered = ml.read_log(cut)
    assert f"recovered {len(recovered.messages)} messages" in r.stdout
    _verify(rrd, rerun_home)
    ents = _entities(rrd)
    steps = {wire_k for wire_k, _ in _rows(ents["/resilient/estimates/p1"], "Scalars:scalars")}
    assert 0 < len(steps) < run.steps
    texts = [v[0] for _, v in _rows(ents["/resilient/events"], "TextLog:text")]
    assert any("was not closed cleanly" in t for t in texts)


def test_rejected_and_late_messages_become_events(tmp_path, rerun_home):
    from nashnet.core import wire
    from nashnet.core.keys import Keys

    run = SyntheticRun(steps=20)
    keys = Keys(run.run)
    msgs = list(run.messages())
    pos = next(i for i, (k, d, _) in enumerate(msgs) if k == keys.out(2) and wire.decode(d).k == 6)
    extra = [(keys.out(3), b"\x93garbage"), (keys.out(4), wire.Report(run.run, "player/4", {}).encode())]
    # player 2's own report: 3 late messages from player 1 and 2 rejected ones
    report2 = wire.Report(run.run, "player/2", {"late": {"1": 3, "3": 0}, "rejected": {"total": 2, "accepted": 5,
                                                                                   "reasons": {"bad_msgpack": 2}}}).encode()
    path = tmp_path / "odd.mcap"
    rrd = tmp_path / "odd.rrd"
    with ml.McapLogWriter(path, run.metadata()) as w:
        for i, (k, d, t) in enumerate(msgs):
            if k == keys.report("player/2"):
                d = report2
            w.write(k, d, t)
            if i == pos:
                for ek, ed in extra:
                    w.write(ek, ed, t)
    st = replay(path, spawn=False).runs[0].stats  # decode and summarise only
    assert st["late"] == 3 and st["rejected_by_participants"] == 2
    assert st["rejected"]["total"] == 2
    assert st["rejected"]["reasons"] == {"bad_msgpack": 1, "wrong_key": 1}
    assert st["steps"] == {str(j): 20 for j in range(1, 6)}
    replay(path, save=rrd)
    texts = [v[0] for _, v in _rows(_entities(rrd)["/resilient/events"], "TextLog:text")]
    assert any(t.startswith("late: player/2 got 3 messages from player 1") for t in texts)
    assert any(t.startswith("rejected: player/2 rejected 2 messages") for t in texts)
    assert sum(t.startswith("rejected message on ") for t in texts) == 2


@pytest.mark.net  # rerun rrd verify/print as subprocesses
def test_replay_keeps_each_runs_rerun_properties_side_by_side(tmp_path, rerun_home):
    """Two runs, one in today's JSON MCAP and one in the msgpack format before it, replayed into
    one recording: each keeps its own properties (rr.send_property under the run's name), which
    `rerun rrd print` lists and the .rrd holds with their values."""
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    ra, rb = SyntheticRun(steps=40, kind="resilient"), SyntheticRun(steps=40, kind="baseline")
    rb.run = "synth-b"
    for path, run, enc in ((a, ra, "json"), (b, rb, "msgpack")):
        with ml.McapLogWriter(path, run.metadata(), encoding=enc) as w:
            for key, data, t in run.messages():
                w.write(key, data, t)
    assert ml.read_log(a).encodings == {"json": len(ml.read_log(a).counts) + 1}  # + the foxglove.Log channel
    assert ml.read_log(b).encodings == {"msgpack": len(ml.read_log(b).counts)}
    rrd = tmp_path / "ab.rrd"
    res = replay([a, b], save=rrd)
    assert [r.stats["properties"]["law"] for r in res.runs] == ["resilient", "baseline"]
    _verify(rrd, rerun_home)
    p = subprocess.run([RERUN, "rrd", "print", str(rrd)], env=rerun_home, capture_output=True, text=True,
                       timeout=120, start_new_session=True)
    assert p.returncode == 0, p.stderr
    for name in ("resilient", "baseline"):
        line = next(x for x in p.stdout.splitlines() if f"/__properties/{name} " in x)
        assert all(c in line for c in ("law", "kappa", "N", "run_id", "step")), line
    props = {}
    for path, chunks in _entities(rrd).items():
        if path.startswith("/__properties/"):
            rb_ = chunks[0].to_record_batch()
            props[path] = {n: rb_.column(n).to_pylist()[0][0] for n in rb_.schema.names if not n.startswith("rerun.")}
    assert props["/__properties/resilient"] == {"law": "resilient", "kappa": 10, "N": ra.N, "step": ra.h,
                                                "run_id": ra.run}
    assert props["/__properties/baseline"]["law"] == "baseline" and props["/__properties/baseline"]["run_id"] == "synth-b"


def test_run_properties_keep_one_type_per_name_and_drop_a_doctored_value():
    # Rerun keeps the first Arrow type it saw under a property name and warns on another:
    # an int kappa is sent as a float, a doctored string kappa is left out, not sent
    from nashnet.display.entities import PROPERTY_TYPES, RunInfo

    props = RunInfo(run="r1", algorithm={"kappa": "10", "step": "0.01"}, n_players=5).properties()
    assert props["kappa"] == 10.0 and type(props["kappa"]) is float and props["N"] == 5
    doctored = RunInfo(run="r2", algorithm={"kappa": '"ten"', "step": "nan"}, n_players=5).properties()
    assert "kappa" not in doctored and "step" not in doctored and doctored["run_id"] == "r2"
    for p in (props, doctored):
        assert all(type(v) is PROPERTY_TYPES[k] for k, v in p.items())
