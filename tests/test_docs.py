"""The documentation holds together: every relative link and image in README.md and in
docs/*.md names a file of the repository (and, for an ``#anchor`` into a markdown file, one
of its headings, by GitHub's anchor rules), and the README stays a front door."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
README_MAX_LINES = 300

# [text](target) and ![alt](target), the target up to whitespace or ")" (an optional
# "title" after it is allowed). Text may hold one level of brackets and inline code.
_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^\s)>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_FENCE = re.compile(r"^\s*(```|~~~)")
_CODE_SPAN = re.compile(r"(`+)(?:(?!\1).)+?\1")
_HEADING = re.compile(r"^\s{0,3}(#{1,6})\s+(.*?)\s*#*\s*$")


def _prose_lines(text: str) -> list[tuple[int, str]]:
    """The lines outside fenced code blocks, with their numbers, inline code removed (a
    link written as code is not a link)."""
    out = []
    fenced = False
    for number, line in enumerate(text.split("\n"), 1):
        if _FENCE.match(line):
            fenced = not fenced
        elif not fenced:
            out.append((number, _CODE_SPAN.sub("", line)))
    return out


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: markup stripped, lowercase, punctuation other than
    hyphens and underscores dropped, spaces to hyphens."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link keeps its text
    text = text.strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """Every heading anchor of a markdown file, with GitHub's -1, -2 ... for repeats."""
    seen: dict[str, int] = {}
    out = set()
    fenced = False
    for line in path.read_text(encoding="utf-8").split("\n"):
        if _FENCE.match(line):
            fenced = not fenced
            continue
        m = None if fenced else _HEADING.match(line)
        if m is None:
            continue
        base = slug(m.group(2))
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.add(base if n == 0 else f"{base}-{n}")
    return out


def links(path: Path) -> list[tuple[int, str]]:
    """The relative link and image targets of one page, with their line numbers."""
    found = []
    for number, line in _prose_lines(path.read_text(encoding="utf-8")):
        for m in _LINK.finditer(line):
            target = m.group(1)
            if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE):  # http:, mailto:, ...
                continue
            found.append((number, target))
    return found


def broken(path: Path) -> list[str]:
    """What is wrong with the relative links of one page, one line each."""
    problems = []
    for number, target in links(path):
        file_part, _, anchor = target.partition("#")
        dest = path if not file_part else (path.parent / file_part).resolve()
        where = f"{path.relative_to(ROOT)}:{number}: {target}"
        if not dest.is_relative_to(ROOT):
            problems.append(f"{where} points outside the repository")
        elif not dest.exists():
            problems.append(f"{where}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            problems.append(f"{where}: {dest.name} has no heading #{anchor}")
    return problems


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_and_image_resolves(page: Path) -> None:
    assert broken(page) == []


def test_the_pages_have_links_to_check() -> None:
    """The checker sees the README's links into docs/ and its figure (it is not vacuous)."""
    targets = {t for _, t in links(ROOT / "README.md")}
    assert "docs/fig4.png" in targets
    assert "docs/sweep.md" in targets
    assert any("#" in t for t in targets)


def test_a_broken_link_or_anchor_is_found(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "a.png").write_bytes(b"")
    (tmp_path / "docs" / "page.md").write_text(
        "# A page: `with code`\n\n## Twice\n\n## Twice\n", encoding="utf-8"
    )
    readme = tmp_path / "README.md"
    good = (
        "![a](docs/a.png) [p](docs/page.md#a-page-with-code) [t](docs/page.md#twice-1) "
        "[self](#top) [web](https://example.org/x) `[code](docs/missing.md)`\n\n# Top\n"
    )
    readme.write_text(good, encoding="utf-8")
    assert broken(readme) == []
    readme.write_text(good + "\n![b](docs/b.png) [q](docs/page.md#no-such) [r](../outside.md)\n")
    problems = broken(readme)
    assert len(problems) == 3, problems
    assert "docs/b.png: no such file" in problems[0]
    assert "no heading #no-such" in problems[1]
    assert "outside the repository" in problems[2]


def test_slug_follows_github() -> None:
    assert slug("What switching saves in closed loop: `dynswitch study`") == (
        "what-switching-saves-in-closed-loop-dynswitch-study"
    )
    assert slug("Installing, the first run and progress") == "installing-the-first-run-and-progress"
    assert slug("Resuming, failures, Ctrl-C") == "resuming-failures-ctrl-c"
    assert slug("The same bytes on any x86-64 CPU") == "the-same-bytes-on-any-x86-64-cpu"
    assert slug("snake_case stays") == "snake_case-stays"


def test_readme_is_a_front_door() -> None:
    lines = (ROOT / "README.md").read_text(encoding="utf-8").count("\n")
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines, at most {README_MAX_LINES}"
