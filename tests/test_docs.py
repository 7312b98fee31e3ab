"""The documentation as a user meets it: README.md is a front page (at most 250 lines, the two
set-up commands the first commands in it), every docs/ page is reachable from it, and no
relative link in README.md, CHANGELOG.md or docs/*.md points at a file that is not there.
Also what `nashnet compose --help` says about the bundled scenarios: every one, from the package."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from nashnet.core.scenario import bundled_names

REPO = Path(__file__).resolve().parent.parent
README = REPO / "README.md"
DOCS = sorted((REPO / "docs").glob("*.md"))
PAGES = [README, REPO / "CHANGELOG.md", *DOCS]

# the project's set-up contract: the README's first two commands, exactly
SETUP = ["python3.11 -m venv .venv && . .venv/bin/activate && pip install -e . && nashnet demo",
         "python3.11 -m venv .venv && . .venv/bin/activate && pip install -e '.[test]' && python -m pytest -q"]

FENCE = re.compile(r"^(```|~~~)")
LINK = re.compile(r"\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")


def code_blocks(text: str) -> list[str]:
    """Fenced and indented code blocks in document order, as CommonMark reads them (an indented
    block needs a blank line before it and is not a list item's continuation)."""
    blocks, lines, i = [], text.splitlines(), 0
    prev_blank, in_list = True, False
    while i < len(lines):
        ln = lines[i]
        if FENCE.match(ln.lstrip()) and not ln.startswith("    "):
            fence = FENCE.match(ln.lstrip()).group(1)
            body = []
            i += 1
            while i < len(lines) and not lines[i].lstrip().startswith(fence):
                body.append(lines[i])
                i += 1
            blocks.append("\n".join(body).strip())
            i, prev_blank, in_list = i + 1, False, False
            continue
        if ln.startswith("    ") and prev_blank and not in_list:
            body = []
            while i < len(lines) and (lines[i].startswith("    ") or not lines[i].strip()):
                body.append(lines[i][4:])
                i += 1
            blocks.append("\n".join(body).strip())
            prev_blank = True
            continue
        if re.match(r"^\s*([-*+]|\d+[.)])\s", ln):
            in_list = True
        elif not ln.strip():
            pass
        elif not ln.startswith(" "):
            in_list = False
        prev_blank = not ln.strip()
        i += 1
    return blocks


def prose(text: str) -> str:
    """The text with code blocks and inline code taken out: links live in the prose."""
    out, in_fence = [], False
    for ln in text.splitlines():
        if FENCE.match(ln.lstrip()):
            in_fence = not in_fence
            continue
        if not in_fence and not ln.startswith("    "):
            out.append(re.sub(r"`[^`]*`", "", ln))
    return "\n".join(out)


def relative_links(page: Path) -> list[str]:
    targets = LINK.findall(prose(page.read_text(encoding="utf-8")))
    return [t for t in targets if not re.match(r"^[a-z][a-z0-9+.-]*:", t) and not t.startswith("#")]


def test_readme_is_a_front_page_of_at_most_250_lines():
    n = len(README.read_text(encoding="utf-8").splitlines())
    assert n <= 250, f"README.md has {n} lines: move reference into docs/ and link it"


def test_the_first_commands_in_the_readme_are_the_two_set_up_commands():
    blocks = code_blocks(README.read_text(encoding="utf-8"))
    assert blocks[:2] == SETUP, f"the README's first code blocks are {blocks[:2]!r}"


def test_code_blocks_are_found_as_markdown_has_them():
    text = "intro\n\n    first cmd\n\ntext\n\n```\nsecond\n```\n\n- item\n\n    list continuation\n"
    assert code_blocks(text) == ["first cmd", "second"]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_every_relative_link_points_at_a_file_that_exists(page):
    assert page.exists(), page
    missing = [t for t in relative_links(page) if not (page.parent / t.split("#")[0]).exists()]
    assert not missing, f"{page.relative_to(REPO)} links to files that do not exist: {missing}"


def test_every_docs_page_is_linked_from_the_readme():
    linked = {(REPO / t.split("#")[0]).resolve() for t in relative_links(README)}
    unlinked = [p.name for p in DOCS if p.resolve() not in linked]
    assert not unlinked, f"README.md links no docs/{', docs/'.join(unlinked)}: add one line each to its docs list"
    assert (REPO / "CHANGELOG.md").resolve() in linked


def test_links_are_found_in_prose_and_not_in_code():
    page = "see [a](docs/a.md) and ![pic\nof it](docs/p.png \"t\") and [w](https://x.org) and `[c](no.md)`\n\n    [d](no2.md)\n"
    assert LINK.findall(prose(page)) == ["docs/a.md", "docs/p.png", "https://x.org"]


def test_no_sample_shows_a_report_field_the_lines_do_not_print():
    # a participant's readable line leaves the trajectory's bytes out (nashnet.runtime.node.print_report)
    for page in PAGES:
        assert "trajectory=b'" not in page.read_text(encoding="utf-8"), page


def test_compose_help_names_every_bundled_scenario(capsys):
    from nashnet.cli import main

    names = bundled_names()
    assert len(names) >= 8 and "energy" in names
    with pytest.raises(SystemExit):
        main(["compose", "--help"])
    out = capsys.readouterr().out
    flat = re.sub(r"-\s+", "-", re.sub(r"\s+", " ", out))  # argparse wraps, also after a hyphen
    missing = [n for n in names if n not in flat]
    assert not missing, f"nashnet compose --help does not name {missing}:\n{out}"


def test_the_version_is_written_in_one_place(capsys):
    import tomllib

    import nashnet
    from nashnet.cli import main

    project = tomllib.loads((REPO / "pyproject.toml").read_text())
    assert "version" not in project["project"] and "version" in project["project"]["dynamic"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "nashnet.__version__"}
    with pytest.raises(SystemExit):
        main(["--version"])
    assert capsys.readouterr().out.strip() == f"nashnet {nashnet.__version__}"


def test_the_extending_examples_are_the_tested_modules():
    """Each example docs/extending.md introduces with "This is `tests/NAME.py`" is that module's
    code, line for line in order (its docstring and comments aside): the doc shows what the
    tests run, not a copy that drifts."""
    text = (REPO / "docs" / "extending.md").read_text()
    cited = re.findall(r"This is\s+`(tests/\w+\.py)`[^`]*?```python\n(.*?)```", text, flags=re.S)
    assert len(cited) >= 3, [c[0] for c in cited]  # the game, the schedule kind, the behaviour
    for path, block in cited:
        source = [ln.split("  #")[0].rstrip() for ln in (REPO / path).read_text().splitlines()]
        at = 0
        for line in (ln.split("  #")[0].rstrip() for ln in block.splitlines()):
            if not line.strip() or line.lstrip().startswith(('"""', "#")):
                continue
            assert line in source[at:], f"{path}: {line!r} is not in the module (after line {at})"
            at = source.index(line, at) + 1
