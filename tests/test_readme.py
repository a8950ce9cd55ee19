"""README.md is for users: short, its tables render, its links lead somewhere."""

from __future__ import annotations

import re
from pathlib import Path

from markdown_it import MarkdownIt

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ["optimizer.md", "trust.md", "drive-log-format.md", "api.md", "operations.md"]


def _pipe_lines_outside_code(text: str) -> list[int]:
    """Line numbers (0-based) of source lines that look like table rows."""
    out, fenced = [], False
    for i, line in enumerate(text.splitlines()):
        if line.startswith("```"):
            fenced = not fenced
        elif not fenced and line.lstrip().startswith("|"):
            out.append(i)
    return out


def _table_lines(text: str) -> set[int]:
    """Source lines that markdown-it renders as part of a table."""
    covered: set[int] = set()
    for token in MarkdownIt("commonmark").enable("table").parse(text):
        if token.type == "table_open" and token.map:
            covered.update(range(*token.map))
    return covered


def test_readme_is_at_most_250_lines() -> None:
    assert len(README.read_text().splitlines()) <= 250


def test_every_table_row_renders_as_a_table() -> None:
    for path in [README, *(ROOT / "docs" / name for name in DOCS)]:
        text = path.read_text()
        stray = sorted(set(_pipe_lines_outside_code(text)) - _table_lines(text))
        lines = text.splitlines()
        assert not stray, f"{path.name}: rows outside a table: {[lines[i] for i in stray]}"


def test_a_broken_table_is_caught() -> None:
    broken = "| a | b |\n| --- | --- |\n| 1 | 2 |\n\n| 3 | 4 |\n"
    assert sorted(set(_pipe_lines_outside_code(broken)) - _table_lines(broken)) == [4]


def test_local_links_lead_to_files() -> None:
    for path in [README, *(ROOT / "docs").glob("*.md")]:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", path.read_text()):
            if "://" in target:
                continue
            assert (path.parent / target).exists(), f"{path.name}: {target}"


def test_no_history_in_the_readme() -> None:
    text = README.read_text().lower()
    assert not re.search(r"\b(first|second|third|\w+th) session\b", text)
