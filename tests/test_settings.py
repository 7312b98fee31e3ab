"""nashnet.settings (every NASHNET_* variable in one place), the command table and the version."""
import argparse
import pathlib
import re

import pytest

from nashnet import settings
from nashnet.cli import COMMANDS, build_parser, main

REPO = pathlib.Path(__file__).resolve().parent.parent
SOURCES = [p for d in ("nashnet", "agents", "attacker", "recorder", "display") for p in (REPO / d).rglob("*.py")]


def test_the_docs_table_is_the_generated_one():
    text = (REPO / "docs" / "settings.md").read_text()
    body = text.split("-->\n", 1)[1].split("\n<!-- end", 1)[0]
    assert body == settings.markdown_table(), "regenerate docs/settings.md's table from nashnet.settings"


def test_no_module_but_settings_reads_a_nashnet_variable():
    direct = re.compile(r"""(environ(\.get)?\s*[(\[]\s*|getenv\(\s*)["']NASHNET_""")
    known = {s.env for s in settings.SPECS} | {env for env, _, _ in settings.OTHER}
    for path in SOURCES:
        if path.name == "settings.py":
            continue
        src = path.read_text()
        assert not direct.search(src), f"{path.relative_to(REPO)} reads a NASHNET_* variable: use nashnet.settings"
        for name in re.findall(r"NASHNET_[A-Z_]+", src):
            assert name in known, f"{path.relative_to(REPO)} names {name}, which nashnet/settings.py does not list"


def test_every_field_parses_and_bad_values_name_the_variable():
    env = {"NASHNET_ID": "3", "NASHNET_START_TIMEOUT": "2.5", "NASHNET_MCAP_BATCH": "off",
           "NASHNET_RECORD_FEED": "direct", "NASHNET_SCHED": "normal", "NASHNET_PEERS": "jammer,player/2",
           "NASHNET_SCENARIO": ""}
    s = settings.from_environ(env)
    assert (s.player_id, s.start_timeout, s.mcap_batch, s.record_feed, s.sched, s.peers) == \
        (3, 2.5, False, "direct", "normal", "jammer,player/2")
    assert settings.from_environ({"NASHNET_MCAP_BATCH": "1"}).mcap_batch is True
    assert s.scenario is None and s.run == "default"  # empty is unset; unset is the default
    assert settings.from_environ({"NASHNET_ID": ""}).player_id == 0
    for var, bad, said in [("NASHNET_ID", "two", "not an integer"), ("NASHNET_START_TIMEOUT", "-1", ">= 0"),
                           ("NASHNET_STALL_TIMEOUT", "inf", "finite"), ("NASHNET_MCAP_BATCH", "maybe", "1 or 0"),
                           ("NASHNET_RECORD_FEED", "both", "tap, direct")]:
        with pytest.raises(settings.SettingsError) as e:
            settings.from_environ({var: bad})
        assert str(e.value).startswith(f"{var}: ") and said in str(e.value), str(e.value)
    with pytest.raises(AttributeError):
        s.run = "other"  # frozen


def test_get_reads_once_and_again_only_when_a_variable_changes(monkeypatch):
    monkeypatch.delenv("NASHNET_RUN", raising=False)
    first = settings.get()
    assert settings.get() is first
    monkeypatch.setenv("NASHNET_RUN", "r7")
    assert settings.get().run == "r7" and settings.get() is settings.get()
    monkeypatch.setenv("OTHER_VARIABLE", "x")  # not ours: no new parse
    assert settings.get() is settings.get()


def test_a_bad_variable_is_one_line_from_the_cli(monkeypatch, capsys):
    monkeypatch.setenv("NASHNET_START_TIMEOUT", "soon")
    assert main(["simulate", "energy", "--json"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == ("nashnet: error: NASHNET_START_TIMEOUT: 'soon' is not a number; "
                           "unset it for the default (60.0)"), err


def test_every_command_is_registered_once_and_resolves():
    names = [c.name for c in COMMANDS]
    assert len(names) == len(set(names))
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert list(sub.choices) == names
    for c in COMMANDS:
        for ref in (c.args, c.main):
            if isinstance(ref, str):  # a wrong "module:function" fails here, not at a user's prompt
                module, _, attr = ref.partition(":")
                assert callable(getattr(__import__(module, fromlist=[attr]), attr)), ref
    for name in ("player", "jammer", "recorder"):  # the launcher's children use the same entries
        from nashnet.runtime import child
        assert name in child.CHILDREN
