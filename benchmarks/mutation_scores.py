"""Per-module mutation scores from a finished ``mutmut run`` (``make mutation`` prints them).

Reads mutmut's own result files (``mutants/**/*.py.meta``) and its exit-code table, so a
mutant counts as mutmut reports it. The score is killed (and timed-out) mutants over all
mutants that were checked ("caught" counts killed, timed-out and type-check failures): a
mutant no selected test reaches counts as surviving, since nothing would catch it.

    python benchmarks/mutation_scores.py [--mutants mutants] [--survivors] [--diffs]

Run it from the project root, where mutmut left ``mutants/``.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

from mutmut.mutation.diff_apply import get_diff_for_mutant
from mutmut.stats import status_by_exit_code

CAUGHT = {"killed", "timeout", "caught by type check"}
UNCHECKED = {"not checked", "skipped", "check was interrupted by user"}


def scores(mutants: Path) -> dict[str, tuple[Counter[str], list[str]]]:
    """Per source file: the count of each status and the names of the uncaught mutants."""
    out: dict[str, tuple[Counter[str], list[str]]] = {}
    for meta in sorted(mutants.rglob("*.py.meta")):
        data = json.loads(meta.read_text())
        counts: Counter[str] = Counter()
        uncaught: list[str] = []
        for name, code in data["exit_code_by_key"].items():
            status = status_by_exit_code[code]
            counts[status] += 1
            if status not in CAUGHT and status not in UNCHECKED:
                uncaught.append(f"{status}: {name}")
        out[str(meta.relative_to(mutants)).removesuffix(".meta")] = (counts, uncaught)
    return out


def _changed_lines(mutant: str, module: str) -> list[str]:
    """The removed and added lines of one mutant's diff, as ``mutmut show`` prints it."""
    diff = get_diff_for_mutant(mutant, path=module)
    return [
        line.rstrip()
        for line in diff.splitlines()
        if line[:1] in "+-" and not line.startswith(("+++", "---"))
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mutants", type=Path, default=Path("mutants"))
    parser.add_argument("--survivors", action="store_true", help="list every uncaught mutant")
    parser.add_argument(
        "--diffs", action="store_true", help="with --survivors, the changed lines of each"
    )
    args = parser.parse_args()
    table = scores(args.mutants)
    print(
        f"{'module':24} {'mutants':>7} {'checked':>7} {'caught':>6} {'survived':>8} "
        f"{'no test':>7} {'other':>5} {'score':>6}"
    )
    failing = False
    for module, (counts, uncaught) in table.items():
        checked = sum(n for s, n in counts.items() if s not in UNCHECKED)
        caught = sum(counts[s] for s in CAUGHT)
        other = checked - caught - counts["survived"] - counts["no tests"]
        score = 100.0 * caught / checked if checked else 0.0
        failing |= score < 80.0 or sum(counts[s] for s in UNCHECKED) > 0
        print(
            f"{module:24} {counts.total():7d} {checked:7d} {caught:6d} {counts['survived']:8d} "
            f"{counts['no tests']:7d} {other:5d} {score:5.1f}%"
        )
        if args.survivors:
            for line in uncaught:
                print(f"    {line}")
                if args.diffs:
                    for changed in _changed_lines(line.split(": ", 1)[1], module):
                        print(f"        {changed}")
    if failing:
        raise SystemExit("a module is below 80%, or not every mutant was checked")


if __name__ == "__main__":
    main()
