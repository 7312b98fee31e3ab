"""Live Rerun streaming from the recorder process (--rerun save FILE.rrd), over real Zenoh."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from nashnet.recorder import mcap_log as ml
from nashnet.display.live import LiveSink, parse_rerun_spec
from nashnet.recorder.process import recorder_argv
from nashnet.recorder.synthetic import SyntheticRun
from nashnet.runtime.zconf import free_ports, loopback_endpoint, wait_port

PY = sys.executable
RERUN = os.path.join(os.path.dirname(PY), "rerun")





def test_parse_rerun_spec():
    assert parse_rerun_spec(["none"]) == ("none", None)
    assert parse_rerun_spec(["spawn"]) == ("spawn", None)
    assert parse_rerun_spec(["save", "a.rrd"]) == ("save", "a.rrd")
    assert parse_rerun_spec("save=a.rrd") == ("save", "a.rrd")
    assert parse_rerun_spec(["connect", "rerun+http://127.0.0.1:9876/proxy"]) == ("connect", "rerun+http://127.0.0.1:9876/proxy")
    assert parse_rerun_spec(["connect"]) == ("connect", None)
    assert parse_rerun_spec(["save"]) == ("save", None)  # the recorder puts it beside the MCAP
    for bad in (["save", "a", "b"], ["spawn", "x"], ["bogus"]):
        with pytest.raises(ValueError):
            parse_rerun_spec(bad)


@pytest.mark.net
def test_recorder_streams_live_to_rrd(tmp_path, rerun_env):
    run = "live1"
    (port,) = free_ports(1)
    out, rrd = tmp_path / "live.mcap", tmp_path / "live.rrd"
    meta = tmp_path / "meta.json"
    srun = SyntheticRun(run=run, steps=400)
    meta.write_text(json.dumps(srun.metadata()))
    argv = recorder_argv(run, str(out), [f"player/{i}" for i in range(1, 6)] + ["jammer"], listen=[loopback_endpoint(port)],
                         metadata=str(meta), rerun=("save", str(rrd)), timeout=40,
                         extra=["--no-multicast-scouting", "--json"])
    rec = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=rerun_env,
                           start_new_session=True)
    pub = None
    try:
        wait_port(port)
        pub = subprocess.Popen([PY, "-m", "nashnet.recorder.synthetic", "--run", run, "--steps", "400", "--rate", "20000",
                                "-e", loopback_endpoint(port), "-l", "tcp/127.0.0.1:0", "--no-multicast-scouting"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        pub_out, pub_err = pub.communicate(timeout=40)
        rec_out, rec_err = rec.communicate(timeout=40)
    finally:
        for p in (rec, pub):
            if p is not None and p.poll() is None:
                p.kill()
                p.communicate()
    assert pub.returncode == 0, pub_err
    assert rec.returncode == 0, rec_err
    res = json.loads(rec_out)
    live = res["live"]
    assert live["error"] is None and live["dropped"] == 0
    assert live["messages"] == res["total"]  # every recorded message went to the live view
    assert live["batches"] >= 2  # in batches, not one by one, not all at the end
    log = ml.read_log(out)
    assert log.metadata["ne"] == srun.metadata()["ne"]
    r = subprocess.run([RERUN, "rrd", "verify", str(rrd)], env=rerun_env, capture_output=True, text=True, timeout=120,
                       start_new_session=True)
    assert r.returncode == 0, r.stdout + r.stderr
    from rerun.chunk import RrdReader

    rows: dict[str, list] = {}
    props = {}
    for c in RrdReader(str(rrd)).stream().to_chunks():
        if c.entity_path == "/__properties/resilient":  # the run's properties (rr.send_property)
            rb = c.to_record_batch()
            props = {n: rb.column(n).to_pylist()[0][0] for n in rb.schema.names if not n.startswith("rerun.")}
        if c.is_static:
            continue
        rb = c.to_record_batch()
        if "Scalars:scalars" in rb.schema.names:
            rows.setdefault(c.entity_path, []).extend(zip(rb.column("step").to_pylist(), rb.column("Scalars:scalars").to_pylist()))
    assert props == {"law": "resilient", "kappa": 10, "N": 5, "step": srun.h, "run_id": run}
    final = srun.final_estimates()
    for j in range(1, 6):
        est = sorted(rows[f"/resilient/estimates/p{j}"])
        assert [s for s, _ in est] == list(range(400))
        np.testing.assert_array_equal(est[-1][1], final[j])
    assert len(rows["/error/resilient/log10"]) == 400
    assert live["relative_error"] == pytest.approx(
        np.linalg.norm(np.concatenate([final[j] for j in range(1, 6)]) - np.tile(srun.ne, 5)) / np.linalg.norm(np.tile(srun.ne, 5)))


def test_live_sink_none_mode_decodes_without_sending(tmp_path):
    srun = SyntheticRun(steps=50)
    sink = LiveSink("none", None, srun.metadata(), interval=0.02).start()
    items = list(srun.messages())
    for i in range(0, len(items), 100):
        sink.feed(items[i:i + 100])
    stats = sink.close()
    assert stats["messages"] == len(items) and stats["error"] is None and stats["relative_error"] is not None
