"""bench/_common.py: the optional anchors and the A/B patches that replace switches in the code."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parent.parent / "bench"
sys.path.insert(0, str(BENCH))
import _common  # noqa: E402


def test_a_missing_anchor_is_a_reason_not_a_crash(monkeypatch, tmp_path):
    monkeypatch.setenv(_common.ANCHOR_ENV, str(tmp_path))
    path, why = _common.anchor(_common.FLOOR_TOOL)
    assert path is None and str(tmp_path) in why and _common.ANCHOR_ENV in why
    (tmp_path / _common.FLOOR_TOOL).write_text("")
    assert _common.anchor(_common.FLOOR_TOOL) == (str(tmp_path / _common.FLOOR_TOOL), "")
    with pytest.raises(SystemExit, match="skipped: disropt_anchor.sh not found"):
        path, why = _common.anchor(_common.DISROPT_TOOL)
        raise SystemExit(f"skipped: {why}")


def test_patches_set_what_they_name_and_refuse_what_does_not_exist(monkeypatch):
    from nashnet.attacker.jammer import Jammer
    from nashnet.recorder.mcap_log import McapLogWriter

    monkeypatch.setattr(Jammer, "RECEIVE", Jammer.RECEIVE)  # restored after the test
    monkeypatch.setattr(McapLogWriter, "count_only", McapLogWriter.count_only)
    _common.apply_patches("nashnet.attacker.jammer:Jammer.RECEIVE=callback;"
                          "nashnet.recorder.mcap_log:McapLogWriter.count_only=true")
    assert Jammer.RECEIVE == "callback" and McapLogWriter.count_only is True
    with pytest.raises(SystemExit, match="does not exist"):
        _common.apply_patches("nashnet.attacker.jammer:Jammer.RECIEVE=callback")  # a typo measures nothing
    with pytest.raises(SystemExit, match="MODULE:ATTR"):
        _common.parse_patch("Jammer.RECEIVE=callback")


@pytest.mark.net
def test_the_processes_a_benchmark_starts_apply_its_patches(tmp_path):
    env = {**os.environ, **_common.patched_env(["nashnet.recorder.process:_Writer.POLL_S=0.02"])}
    code = "import json; from nashnet.recorder.process import _Writer; print(json.dumps(_Writer.POLL_S))"
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=tmp_path, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout) == 0.02
    plain = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert json.loads(plain.stdout) == 0.005  # what ships
