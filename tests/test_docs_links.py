"""Every relative link in docs/ and the README resolves, every docs page is in the
index, and a path the docs name in backticks (`docs/...`) exists: a moved page leaves no
dangling reference."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
NAMED = re.compile(r"`(docs/[A-Za-z0-9_./-]+\.(?:md|png|py))`")
EXTERNAL = ("http://", "https://", "mailto:")


def pages(root: Path) -> list[Path]:
    return sorted([*(root / "docs").rglob("*.md"), root / "README.md"])


def broken(root: Path) -> list[str]:
    """Each link or named path that does not resolve, as "page: target"."""
    out = []
    for page in pages(root):
        text = page.read_text(encoding="utf-8")
        for target in LINK.findall(text):
            if target.startswith(EXTERNAL) or target.startswith("#"):
                continue
            path = target.split("#", 1)[0]
            if path and not (page.parent / path).exists():
                out.append(f"{page.relative_to(root)}: {target}")
        for named in NAMED.findall(text):
            if not (root / named).exists():
                out.append(f"{page.relative_to(root)}: {named}")
    return out


def unindexed(root: Path) -> list[str]:
    index = (root / "docs" / "README.md").read_text(encoding="utf-8")
    linked = {(root / "docs" / t.split("#", 1)[0]).resolve() for t in LINK.findall(index)}
    return [p.relative_to(root).as_posix() for p in sorted((root / "docs").rglob("*"))
            if p.suffix in (".md", ".py") and p.name != "README.md" and p.resolve() not in linked]


def test_every_relative_link_and_named_path_resolves():
    assert broken(ROOT) == []


def test_every_docs_page_is_in_the_index():
    assert unindexed(ROOT) == []


def test_a_planted_broken_link_is_found(tmp_path):
    (tmp_path / "docs" / "results").mkdir(parents=True)
    (tmp_path / "docs" / "guide.md").write_text("See [the table](results/table.md), "
                                                "[the web](https://example.org) and [here](#top).\n")
    (tmp_path / "docs" / "README.md").write_text("- [guide.md](guide.md): a guide.\n")
    (tmp_path / "README.md").write_text("Start with `docs/guide.md`; figures in `docs/results/fig.png`.\n")
    assert broken(tmp_path) == ["README.md: docs/results/fig.png", "docs/guide.md: results/table.md"]
    (tmp_path / "docs" / "results" / "table.md").write_text("| a |\n")
    (tmp_path / "docs" / "results" / "fig.png").write_bytes(b"")
    assert broken(tmp_path) == []
    assert unindexed(tmp_path) == ["docs/results/table.md"]
