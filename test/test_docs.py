"""The README stays a front door and the documentation stays whole (no ROS).

The README is short enough to read in a few minutes and starts with the two commands; every
page of docs/ is reachable from it; every relative link and image of the README and of
docs/ points at a file that exists (and, with a ``#fragment``, at a heading of that page,
as GitHub names its anchors); and neither the documentation nor the code speaks of the
project's history (rounds, issue numbers, sessions): that goes to CHANGELOG.md. The
generated tables of docs/ are checked by test_readme_tables.py.
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
MAX_LINES, MAX_CHARS = 400, 25_000

#: markdown files whose links are checked
PAGES = sorted([README, *DOCS.rglob("*.md"), ROOT / "CHANGELOG.md", ROOT / "bags" / "README.md"])
#: where history wording is not allowed (CHANGELOG.md is where it belongs; test/ names
#: tests by behaviour on its own)
WORDING_ROOTS = ("README.md", "docs", "density_planner_ros", "tools", "benchmarks", "config",
                 "launch", "msg_defs", "bags/README.md", "Makefile", "setup.py", "setup.cfg",
                 "package.xml")
WORDING_SUFFIXES = {".md", ".py", ".yaml", ".yml", ".msg", ".srv", ".cfg", ".xml", ".txt",
                    ".rviz", ".sh", ""}
#: history wording: rounds and sessions of work, tracker numbers. Technical uses stay
#: allowed (an importance sampler's "refinement rounds", the simulator's session).
HISTORY = re.compile(
    r"\b(?:this|previous|last|prior) (?:round|session)s?\b"
    r"|\brounds? (?:before|ago)\b"
    r"|\bissues? ?#?\d+"
    r"|\bissue-\d+"
    r"|\bthe issue(?:'s)?\b", re.IGNORECASE)

_FENCE = re.compile(r"^\s*(```|~~~)")
_LINK = re.compile(r"!?\[(?:[^\]\[]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_CODE_SPAN = re.compile(r"`+[^`]*`+")


def _prose_lines(text: str) -> list[tuple[int, str]]:
    """(line number, line) outside fenced code blocks."""
    out, fenced = [], False
    for n, line in enumerate(text.splitlines(), 1):
        if _FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            out.append((n, line))
    return out


def github_anchor(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, inline markup and punctuation
    dropped (letters, digits, ``_``, ``-`` and spaces kept), each space a hyphen."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)    # a link's text
    text = text.replace("`", "").replace("*", "").strip().lower()
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """Every heading anchor of a markdown page (a repeated heading gets -1, -2, ...)."""
    counts: dict[str, int] = {}
    found = set()
    for _, line in _prose_lines(path.read_text(encoding="utf-8")):
        m = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        base = github_anchor(m.group(1))
        k = counts.get(base, 0)
        counts[base] = k + 1
        found.add(f"{base}-{k}" if k else base)
    return found


def links(path: Path) -> list[tuple[int, str]]:
    """(line, target) of every markdown link and image outside code."""
    out = []
    for n, line in _prose_lines(path.read_text(encoding="utf-8")):
        for m in _LINK.finditer(_CODE_SPAN.sub("", line)):
            out.append((n, m.group(1)))
    return out


def broken_links(path: Path, root: Path = ROOT) -> list[str]:
    """The relative links of ``path`` that lead nowhere (or out of ``root``), each as
    ``file:line: target``."""
    bad = []
    for n, target in links(path):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):      # http:, mailto:, ...
            continue
        file_part, _, fragment = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        where = f"{path.relative_to(root)}:{n}: {target}"
        if root not in dest.parents and dest != root:
            bad.append(f"{where} (outside the repository)")
        elif not dest.exists():
            bad.append(f"{where} (no such file)")
        elif fragment and dest.suffix == ".md" and fragment not in anchors(dest):
            bad.append(f"{where} (no such heading)")
    return bad


def test_the_readme_is_a_front_door_of_at_most_400_lines_and_25000_characters():
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= MAX_LINES, f"README.md has {len(text.splitlines())} lines"
    assert len(text) <= MAX_CHARS, f"README.md has {len(text)} characters"


def test_the_readme_shows_make_demo_and_make_test_first():
    text = README.read_text(encoding="utf-8")
    block = re.search(r"```[a-z]*\n(.*?)```", text, re.S)
    assert block is not None, "README.md shows no command"
    commands = [ln.split("#")[0].strip() for ln in block.group(1).splitlines()]
    assert [c for c in commands if c][:2] == ["make demo", "make test"]
    assert text.index(block.group(0)) < text.index("\n## "), "the commands come first"


def test_every_docs_page_is_linked_from_the_readme():
    linked = {(README.parent / t.partition("#")[0]).resolve() for _, t in links(README)}
    missing = [p.name for p in sorted(DOCS.glob("*.md")) if p.resolve() not in linked]
    assert not missing, f"docs pages the README does not link: {missing}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves_to_a_file_and_heading(page: Path):
    assert not broken_links(page), "\n".join(broken_links(page))


def _wording_files() -> list[Path]:
    files = []
    for name in WORDING_ROOTS:
        p = ROOT / name
        candidates = [p] if p.is_file() else sorted(p.rglob("*")) if p.is_dir() else []
        files += [f for f in candidates if f.is_file() and f.suffix in WORDING_SUFFIXES
                  and "__pycache__" not in f.parts]
    return files


def test_no_history_wording_in_the_documentation_or_the_code():
    hits = []
    for f in _wording_files():
        try:
            text = f.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        for n, line in enumerate(text.splitlines(), 1):
            m = HISTORY.search(line)
            if m:
                hits.append(f"{f.relative_to(ROOT)}:{n}: {m.group(0)!r}")
    assert not hits, ("history wording (rounds, issue numbers, sessions) belongs in "
                      "CHANGELOG.md:\n" + "\n".join(hits))


def test_the_checks_catch_what_they_are_for(tmp_path: Path):
    """Each check fails on the defect it is for: a missing file, a missing heading, history
    wording; and the anchors are GitHub's."""
    assert github_anchor("Probabilistic collision monitor for Nav2: `path_monitor`") == \
        "probabilistic-collision-monitor-for-nav2-path_monitor"
    assert github_anchor("Estimate versus sample count (the paper's Fig. 5)") == \
        "estimate-versus-sample-count-the-papers-fig-5"
    (tmp_path / "docs").mkdir()
    (tmp_path / "README.md").write_text("# Top\n", encoding="utf-8")
    page = tmp_path / "docs" / "page.md"
    page.write_text("# A page\n\n## Twice\n\n## Twice\n\n[ok](#twice-1) [ok](../README.md#top)"
                    " [bad](#nowhere) [bad](missing.md) [bad](../README.md#gone)"
                    " [out](../../x.md) `[code](x.md)`\n\n"
                    "```\n[fenced](absent.md)\n```\n", encoding="utf-8")
    bad = broken_links(page, tmp_path)
    assert [b.split(": ", 1)[1] for b in bad] == [
        "#nowhere (no such heading)", "missing.md (no such file)",
        "../README.md#gone (no such heading)", "../../x.md (outside the repository)"], bad
    for text in ("as measured this round", "the previous round's table", "(issue 15)",
                 "issue-14 band", "the issue's target", "since the last session"):
        assert HISTORY.search(text), text
    for text in ("two refinement rounds", "earlier rounds of the sampler", "round(x, 3)",
                 "the simulator session", "an issue with the grid"):
        assert not HISTORY.search(text), text
