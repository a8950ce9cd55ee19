"""Merging trust tables: the same summary as the bench writes over all the runs at once."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from benchmarks.merge_trust import main

KEPT = Path(__file__).parents[2] / "benchmarks/results/2026-12-21-trust-summed-height-amd"


def _split(tmp_path: Path) -> tuple[Path, Path, dict]:
    whole = json.loads((KEPT / "trust.json").read_text())
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps({"runs": whole["runs"][:3]}))
    b.write_text(json.dumps({"runs": whole["runs"][3:]}))
    return a, b, whole


def test_two_halves_of_a_table_merge_into_the_whole(tmp_path: Path) -> None:
    a, b, whole = _split(tmp_path)
    assert main([str(tmp_path / "out"), str(a), str(b)]) == 0
    merged = json.loads((tmp_path / "out" / "trust.json").read_text())
    assert merged == whole
    assert (tmp_path / "out" / "trust.md").read_text() == (KEPT / "trust.md").read_text()


def test_a_run_in_two_tables_is_refused_by_name(tmp_path: Path) -> None:
    a, _, _ = _split(tmp_path)
    with pytest.raises(SystemExit, match="good seed 0 is also in"):
        main([str(tmp_path / "out"), str(a), str(a)])
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("text", "says"),
    [
        (None, "cannot be read"),
        ("{", "not JSON"),
        ('{"summary": 1}', "no 'runs' list"),
        ('{"runs": [{"scenario": "good", "seed": 0}]}', "runs[0] has no verdict, sensors"),
    ],
)
def test_a_file_that_is_no_trust_table_is_named(tmp_path: Path, text, says) -> None:
    bad = tmp_path / "bad.json"
    if text is not None:
        bad.write_text(text)
    with pytest.raises(SystemExit, match=f"{re.escape(str(bad))}: .*{re.escape(says)}"):
        main([str(tmp_path / "out"), str(bad)])
    assert not (tmp_path / "out").exists()
