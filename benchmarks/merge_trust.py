"""One trust table from the runs of several ``soac bench --trust`` outputs.

The trust bench skips runs whose result files are in its output folder, so a table grows
by running more seeds into the same folder; when the earlier runs' folder is gone (another
machine's) but their ``trust.json`` was kept, this puts the runs of each
``trust.json`` given into one table and one summary, as the bench would have written them
had every run been in one folder. The same scenario and seed in two files is refused:
which of the two runs counts would otherwise be silent.

    .venv/bin/python benchmarks/merge_trust.py OUT a/trust.json b/trust.json ...

Only runs of the same code and settings belong in one table; the script cannot tell, so
the table's README must say which commits the runs came from.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from soac.bench.trust import TrustRun, summarize, write_summary

FIELDS = ("scenario", "seed", "verdict", "sensors")
"""What the merge needs of each of a ``trust.json``'s runs; ``bad`` and ``good`` are derived."""


def read_runs(path: Path) -> list[TrustRun]:
    """The runs of one ``trust.json``, as the bench built them; ``ValueError`` naming the
    file, and the run and field, where it is not one."""
    try:
        rows = json.loads(path.read_text())["runs"]
    except OSError as e:
        raise ValueError(f"{path}: cannot be read ({e.strerror})") from e
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not JSON ({e.msg}, line {e.lineno})") from e
    except (KeyError, TypeError) as e:
        raise ValueError(f"{path}: no 'runs' list: not a trust.json") from e
    if not isinstance(rows, list):
        raise ValueError(f"{path}: 'runs' is not a list")
    for i, r in enumerate(rows):
        missing = [f for f in FIELDS if not isinstance(r, dict) or f not in r]
        if missing:
            raise ValueError(f"{path}: runs[{i}] has no {', '.join(missing)}")
    return [TrustRun(*(r[f] for f in FIELDS)) for r in rows]


def merge(paths: list[Path]) -> dict[str, Any]:
    runs: dict[tuple[str, int], tuple[TrustRun, Path]] = {}
    for path in paths:
        for run in read_runs(path):
            key = (run.scenario, run.seed)
            if key in runs:
                raise ValueError(
                    f"{path}: {run.scenario} seed {run.seed} is also in {runs[key][1]}"
                )
            runs[key] = (run, path)
    return summarize([r for r, _ in runs.values()])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path, help="folder for the merged trust.json and trust.md")
    ap.add_argument("inputs", type=Path, nargs="+", help="trust.json files of earlier runs")
    args = ap.parse_args(argv)
    try:
        summary = merge(args.inputs)
    except ValueError as e:
        raise SystemExit(f"merge_trust: {e}") from e
    write_summary(args.out, summary)
    print((args.out / "trust.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
