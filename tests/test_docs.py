"""The project explains itself: every document it cites lies inside it.

A clone has no neighbouring folders, so every relative link in the repository's Markdown files,
and every docs file a Python docstring, comment or snippet names, must resolve inside the
repository (and a ``#fragment`` must name a heading of its target, GitHub's way). No file may cite
the team's inputs outside the repository (``../shared``, a bare METHOD.md or FORMATS.md).
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SKIP_DIRS = {".venv", "out", ".git", "node_modules", "__pycache__", ".pytest_cache", ".hypothesis"}
_LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)|!\[[^\]]*\]\(([^)\s]+)\)")


def relative_links(text: str) -> list[str]:
    """Targets of the Markdown links and images in ``text`` that are relative paths (``#anchor`` kept)."""
    out = []
    for m in _LINK.finditer(text):
        target = m.group(1) or m.group(2)
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue                       # http:, mailto:, an anchor in the same file
        out.append(target)
    return out


def heading_slugs(text: str) -> set[str]:
    """GitHub's anchors of a Markdown file's headings (lower case, punctuation out, spaces to hyphens)."""
    slugs = set()
    for line in text.splitlines():
        m = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if m:
            slugs.add(re.sub(r"[^\w\- ]", "", m.group(1).strip().lower()).replace(" ", "-"))
    return slugs


def _files(pattern: str) -> list[Path]:
    return sorted(p for p in ROOT.rglob(pattern) if not SKIP_DIRS & set(p.relative_to(ROOT).parts))


MARKDOWN = _files("*.md")
SOURCES = _files("*.py") + _files("*.glsl") + _files("*.hlsl") + [ROOT / "dev", ROOT / "pyproject.toml"]


def test_the_docs_exist():
    for name in ("METHOD.md", "FORMATS.md", "IMPORT.md"):
        assert (ROOT / "docs" / name).is_file(), name


@pytest.mark.parametrize("md", MARKDOWN, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves_inside_the_repository(md):
    for target in relative_links(md.read_text(encoding="utf-8")):
        path_part, _, fragment = target.partition("#")
        path = (md.parent / path_part).resolve() if path_part else md
        assert path.is_relative_to(ROOT), f"{md.name}: {target} leaves the repository"
        assert path.exists(), f"{md.name}: {target} does not exist"
        if fragment and path.suffix == ".md":
            assert fragment in heading_slugs(path.read_text(encoding="utf-8")), f"{md.name}: no heading #{fragment}"


def test_every_cited_document_is_in_docs():
    """Code, snippets, scripts and the README cite docs/METHOD.md and docs/FORMATS.md (a bare name is a
    citation of a file the clone does not have; a quoted "FORMATS.md" is a file name, as in an export);
    every docs/ file named exists; nothing cites the team's folder outside the repository."""
    bad, missing = [], []
    bare = re.compile(r"(?<![\w/\"'\[])(?<!\]\()(METHOD|FORMATS)\.md")
    for f in SOURCES + MARKDOWN:
        if f == Path(__file__).resolve():
            continue
        text = f.read_text(encoding="utf-8")
        where = f.relative_to(ROOT)
        if f.parent != ROOT / "docs":
            bad += [f"{where}: {m.group(0)} (cite docs/{m.group(0)})" for m in bare.finditer(text)]
        for m in re.finditer(r"docs/([\w.-]+\.(?:md|png))", text):
            if not (ROOT / "docs" / m.group(1)).is_file():
                missing.append(f"{where}: docs/{m.group(1)}")
        if re.search(r"\.\./shared/\w+\.md|/work/shared", text):
            bad.append(f"{where}: cites a folder outside the repository")
    assert not bad, bad
    assert not missing, missing
