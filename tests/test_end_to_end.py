"""End to end: the README's main job, and the recorder holding every message sent."""
import collections
import json
import os
import subprocess
import sys

import pytest

import nashnet
from nashnet.core import wire
from nashnet.recorder.mcap_log import read_log
from nashnet.runtime.launcher import run

from conftest import energy_dict

RERUN = os.path.join(os.path.dirname(sys.executable), "rerun")


pytestmark = pytest.mark.net  # the whole file starts Zenoh peers / child processes


def sent_per_key(reports):
    sent = collections.Counter()
    for role, rep in reports.items():
        if role != "recorder":
            sent.update(rep["published"])
    return sent


@pytest.mark.parametrize("feed", ["tap", "direct"])
def test_recorder_holds_every_message_at_full_lockstep_speed(tmp_path, monkeypatch, feed):
    """The same record whether the recorder takes the hot traffic from the jammer's taps (the
    default) or subscribes to it itself (NASHNET_RECORD_FEED=direct)."""
    monkeypatch.setenv("NASHNET_RECORD_FEED", feed)
    sc = nashnet.scenario_from_dict(energy_dict(duration=8.0, attack=False))
    res = run(sc, out_dir=tmp_path, record=True, timeout=120)
    assert res.ok, res.problems
    log = read_log(res.mcap)
    assert log.closed_cleanly
    got = collections.Counter(m[0] for m in log.messages)
    sent = sent_per_key(res.reports)
    prefix = f"nashnet/{res.run}"
    rec, jam = res.reports["recorder"], res.reports["jammer"]
    assert rec["feed"] == feed
    if feed == "tap":  # the taps are the transport: their items are in the MCAP, they are not
        taps = sent.pop(f"{prefix}/tap/jammer")
        assert taps == jam["tap"]["messages"] == rec["tap"]["messages"] > 0
        assert rec["tap"]["gaps"] == 0 and rec["tap"]["rejected"]["total"] == 0
        assert rec["tap"]["items"] == jam["tap"]["items"] == 2 * 5 * sc.steps and jam["tap"]["unsent"] == 0
    else:
        assert "tap" not in jam and f"{prefix}/tap/jammer" not in sent
    for key, n in sent.items():
        assert got[key] == n, key
    for j in range(1, 6):
        assert got[f"{prefix}/out/{j}"] == sc.steps
    for i in range(1, 6):  # one bundle a receiver and step, holding every in-edge's estimate
        assert got[f"{prefix}/in/{i}"] == sc.steps
    per_edge = collections.Counter()
    for topic, _, _, _, data in log.messages:
        if "/in/" in topic:
            rec = wire.decode(data, key=topic)
            assert not rec.jam  # no attack
            per_edge.update((rec.dst, e.src) for e in rec.est)
    assert per_edge == {tuple(e): sc.steps for e in sc.edge_index()}
    # publish time is the sender's stamp, log time the receive time (the jammer's, for what came in
    # a tap), sequences count up per channel
    seqs = collections.defaultdict(list)
    for topic, log_time, publish_time, seq, _ in log.messages:
        assert publish_time <= log_time + 5_000_000_000
        seqs[topic].append(seq)
    assert all(s == list(range(s[0], s[0] + len(s))) for s in seqs.values())


def test_demo_is_the_main_job(tmp_path, rerun_env):
    p = subprocess.run([sys.executable, "-m", "nashnet", "demo", "--json", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=600, env=rerun_env, start_new_session=True)
    assert p.returncode == 0, p.stderr[-2000:]
    d = json.loads(p.stdout)
    assert d["ok"] and d["baseline"]["ok"], (d["problems"], d["baseline"]["problems"])
    assert d["relative_error"] < 1e-6 and d["time_to_tol"] is not None
    assert d["messages"]["dropped"] > 0 and d["messages"]["sent"] == 5 * d["steps"]
    assert os.path.exists(d["mcap"]) and os.path.exists(d["baseline"]["mcap"])
    v = subprocess.run([RERUN, "rrd", "verify", d["rrd"]], capture_output=True, text=True, timeout=120,
                       env=rerun_env, start_new_session=True)
    assert v.returncode == 0, v.stderr
    # the MCAP of the resilient run holds exactly what its participants say they sent
    got = collections.Counter(m[0] for m in read_log(d["mcap"]).messages)
    assert sum(v for k, v in got.items() if "/out/" in k) == d["messages"]["sent"]
