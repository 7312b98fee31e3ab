"""The marker split holds: an unmarked test that opens a Zenoh session or starts a process fails
(tests/conftest.py), so `pytest -m "not net and not docker"` stays the pure suite."""
from pathlib import Path

pytest_plugins = ["pytester"]

INNER = '''
import subprocess

import pytest
import zenoh


def test_opens_a_session():
    zenoh.open(zenoh.Config())


def test_starts_a_process():
    subprocess.run(["true"])


def test_catches_the_refusal():
    try:
        zenoh.open(zenoh.Config())
    except RuntimeError:
        pass


@pytest.mark.net
def test_marked_may():
    assert zenoh.open is not None


def test_pure():
    assert 1 + 1 == 2
'''


def test_unmarked_tests_that_touch_the_network_fail_and_say_which_marker(pytester):
    pytester.makeconftest((Path(__file__).parent / "conftest.py").read_text())
    pytester.makeini("[pytest]\nmarkers =\n    net: networked\n    docker: containers\n")
    pytester.makepyfile(test_inner=INNER)
    result = pytester.runpytest_inprocess("-p", "no:cacheprovider", "-q")
    # the one that caught the refusal passes its call and errors at teardown
    result.assert_outcomes(passed=3, failed=2, errors=1)
    result.stdout.fnmatch_lines(["*test_catches_the_refusal opens a Zenoh session without the net marker*"])
    result.stdout.fnmatch_lines(["*test_opens_a_session opens a Zenoh session but is not marked net*",
                                 "*test_starts_a_process starts a process*not marked net*"])
