"""README.md and docs/*.md point only at what exists: markdown links and images, and every
backticked repository path (`agent/...`, `docs/...`, `ARCHITECTURE.md`, ...)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
# a backticked path into the repository's own folders (not a run folder the reader creates)
_PATH = re.compile(r"`((?:agent|world|protocol|deploy|docs|tests|\.ci)/[\w./-]*\w|[A-Z]+\.md)`")


def references(page: Path) -> list[tuple[str, Path]]:
    text = page.read_text(encoding="utf-8")
    found = []
    for target in _LINK.findall(text):
        if "://" in target or target.startswith("#"):
            continue
        found.append((target, (page.parent / target.split("#")[0]).resolve()))
    for target in _PATH.findall(text):
        if "__pycache__" in target or "*" in target:
            continue
        found.append((target, ROOT / target))
    return found


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_reference_resolves(page):
    missing = [target for target, path in references(page) if not path.exists()]
    assert not missing, f"{page.relative_to(ROOT)} points at missing files: {missing}"


def test_the_check_sees_a_missing_file(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("see [the map](no-such-file.md) and `docs/no-such-page.md`\n")
    assert [target for target, path in references(page) if not path.exists()] == [
        "no-such-file.md",
        "docs/no-such-page.md",
    ]


def test_readme_stays_short():
    assert len((ROOT / "README.md").read_text(encoding="utf-8").splitlines()) <= 150
