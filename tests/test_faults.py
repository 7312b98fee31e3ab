"""Faults: kill -9 of the launcher (before the start, mid-run) leaves no process behind within
10 s; kill -9 of a player, the jammer or the recorder fails the run with one line naming it,
and with --json with one JSON object whose ok is false."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from conftest import energy_dict


pytestmark = pytest.mark.net  # the whole file starts Zenoh peers / child processes


def procs_of(run_id: str) -> list[int]:
    """Pids of every process whose command line names the run (the launcher and its children)."""
    me, out = os.getpid(), []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == me:
            continue
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                cmd = f.read().decode(errors="replace")
            with open(f"/proc/{pid}/stat") as f:
                state = f.read().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if run_id in cmd and "nashnet" in cmd and state != "Z":
            out.append(int(pid))
    return out


def child_pid(run_id: str, *words: str) -> int | None:
    for pid in procs_of(run_id):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                argv = f.read().decode(errors="replace").split("\0")
        except OSError:
            continue
        if len(argv) > 3 and argv[3] == words[0] and all(w in argv for w in words[1:]):
            return pid
    return None


def wait_for(cond, timeout: float, step: float = 0.1):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = cond()
        if v:
            return v
        time.sleep(step)
    return cond()


def launch(tmp_path, run_id, duration=600.0, *extra):
    scen = tmp_path / "long.json"
    scen.write_text(json.dumps(energy_dict(duration=duration)))
    return subprocess.Popen([sys.executable, "-m", "nashnet", "run", str(scen), "--run", run_id,
                             "--out", str(tmp_path), "--timeout", "120", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def cleanup(p, run_id):
    if p.poll() is None:
        os.killpg(p.pid, signal.SIGKILL)
    for pid in procs_of(run_id):
        try:
            os.killpg(pid, signal.SIGKILL)
        except OSError:
            pass


@pytest.mark.parametrize("when", ["before-start", "mid-run"])
def test_kill_9_of_the_launcher_leaves_no_process(tmp_path, when):
    run_id = f"orphans-{when}-{os.getpid()}"
    p = launch(tmp_path, run_id, 600.0, "--no-record")
    try:
        if when == "before-start":  # the first child is up: nobody has stepped yet
            assert wait_for(lambda: len(procs_of(run_id)) >= 2, 60), "no child started"
        else:  # everyone is up and stepping
            assert wait_for(lambda: len(procs_of(run_id)) >= 7, 60), "the run did not start"
            assert wait_for(lambda: list(tmp_path.glob(f"{run_id}/credentials")), 10)
            time.sleep(2.0)
        os.kill(p.pid, signal.SIGKILL)
        p.wait(10)
        left = wait_for(lambda: not procs_of(run_id), 10)
        assert left, f"still running 10 s after the launcher died: {procs_of(run_id)}"
    finally:
        cleanup(p, run_id)


@pytest.mark.parametrize("victim, words, as_json", [
    ("player/3", ("player", "--id", "3"), False),
    ("jammer", ("jammer",), True),
    ("recorder", ("recorder",), True),
])
def test_kill_9_of_a_participant_names_it(tmp_path, victim, words, as_json):
    run_id = f"victim-{victim.replace('/', '')}-{os.getpid()}"
    p = launch(tmp_path, run_id, 600.0, *(["--json"] if as_json else []))
    try:
        assert wait_for(lambda: len(procs_of(run_id)) >= 8, 60), "the run did not start"
        pid = wait_for(lambda: child_pid(run_id, *words), 10)
        assert pid, f"no {victim} process"
        time.sleep(3.0)  # past the start barrier, stepping
        os.kill(pid, signal.SIGKILL)
        out, err = p.communicate(timeout=60)
    finally:
        cleanup(p, run_id)
    assert p.returncode == 1
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("\r")]
    lines = [ln.split("\r")[-1] for ln in lines]  # the progress line is overwritten with \r
    lines = [ln for ln in lines if ln.strip() and "\x1b" not in ln]
    assert len(lines) == 1 and victim in lines[0] and "Traceback" not in err, err
    if as_json:
        assert out.count("\n") == 1
        d = json.loads(out)
        assert d["ok"] is False and any(victim in q for q in d["problems"])
    else:
        assert out == ""


BLOWS_UP = '''
def blows_up(i, x):
    return -100.0 * x[i - 1] - 1.0   # a concave "cost": the estimates double every step
'''


def test_a_diverging_networked_run_says_so_at_once(tmp_path, monkeypatch):
    """Non-finite estimates are caught where they appear: 'diverged at step k', exit 3, long
    before any stall timeout; with --json one object with ok false."""
    import nashnet

    (tmp_path / "usergrad_faults.py").write_text(BLOWS_UP)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PYTHONPATH", str(tmp_path) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    d = energy_dict(duration=400.0, attack=False)
    d["game"] = {"kind": "python", "gradient": "usergrad_faults:blows_up", "players": 5, "x0": [-0.1] * 5}
    k = nashnet.simulate(nashnet.scenario_from_dict(d)).diverged_at
    assert k is not None
    scen = tmp_path / "diverges.json"
    scen.write_text(json.dumps(d))
    p = subprocess.run([sys.executable, "-m", "nashnet", "run", str(scen), "--no-record", "--json",
                        "--out", str(tmp_path), "--timeout", "120"], capture_output=True, text=True, timeout=180)
    assert p.returncode == 3, p.stderr
    assert "stalled" not in p.stderr
    out = json.loads(p.stdout)
    assert out["ok"] is False and "diverged at step" in out["problems"][0]
    # where the simulator's error curve stops being finite, give or take the few steps between the
    # stacked norm's overflow and one player's
    said = int(out["problems"][0].split("diverged at step ")[1].split(":")[0])
    assert abs(said - k) <= 3, (said, k)
