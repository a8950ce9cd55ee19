"""Reading the drive log's CSV files: header, comma separators, strictly increasing ``t_us``."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

from soac.log.problems import Problem

TRAJECTORY_HEADER = ["t_us", "tx", "ty", "tz", "qw", "qx", "qy", "qz"]
CAMERA_HEADERS = (["t_us", "image"], ["t_us", "image", "mask"])
LIDAR_HEADER = ["t_us", "points"]
MAX_CSV_BYTES = 256 << 20


@dataclass
class CsvTable:
    """The rows of one CSV file that passed the row rules, with their 1-based line numbers."""

    header: list[str]
    rows: list[list[str]] = field(default_factory=list)
    lines: list[int] = field(default_factory=list)
    t_us: list[int] = field(default_factory=list)


def read_csv(
    path: Path, label: str, allowed_headers: tuple[list[str], ...], problems: list[Problem]
) -> CsvTable | None:
    """Parse ``path``; append a problem per broken row and return the good rows.

    ``label`` is the path shown in problems (relative to the log root). A missing file or a
    wrong header makes the whole table unusable (``None``); a bad row only drops that row.
    """
    if not path.is_file():
        problems.append(Problem(label, "file is missing"))
        return None
    if path.stat().st_size > MAX_CSV_BYTES:
        problems.append(Problem(label, f"file is larger than {MAX_CSV_BYTES} bytes"))
        return None
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        problems.append(Problem(label, f"not UTF-8 text ({exc.reason} at byte {exc.start})"))
        return None
    reader = csv.reader(text.splitlines())
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        problems.append(Problem(f"{label}:1", "empty file, expected a header row"))
        return None
    if header not in allowed_headers:
        expected = " or ".join(",".join(h) for h in allowed_headers)
        problems.append(
            Problem(f"{label}:1", f"header is {','.join(header)!r}, expected {expected}")
        )
        return None
    table = CsvTable(header=header)
    last_t: int | None = None
    try:
        for line_no, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            where = f"{label}:{line_no}"
            if len(row) != len(header):
                problems.append(Problem(where, f"has {len(row)} columns, header has {len(header)}"))
                continue
            cell = row[0].strip()
            try:
                t = int(cell)
            except ValueError:
                problems.append(Problem(where, f"t_us {cell!r} is not an integer"))
                continue
            if last_t is not None and t <= last_t:
                kind = "duplicate" if t == last_t else "decreasing"
                problems.append(
                    Problem(where, f"t_us {t} is {kind}: rows must have strictly increasing t_us")
                )
                continue
            last_t = t
            table.rows.append([c.strip() for c in row])
            table.lines.append(line_no)
            table.t_us.append(t)
    except csv.Error as exc:
        problems.append(Problem(f"{label}:{reader.line_num}", f"malformed CSV ({exc})"))
    return table


def parse_floats(
    cells: list[str], names: list[str], where: str, problems: list[Problem]
) -> list[float] | None:
    """Cells to finite floats, or ``None`` with a problem naming the first bad column."""
    values: list[float] = []
    for name, cell in zip(names, cells, strict=True):
        try:
            v = float(cell)
        except ValueError:
            problems.append(Problem(where, f"{name} {cell!r} is not a number"))
            return None
        if not math.isfinite(v):
            problems.append(Problem(where, f"{name} is {cell}, numbers must be finite"))
            return None
        values.append(v)
    return values


def write_csv(path: Path, header: list[str], rows: list[list[object]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(header)
        w.writerows(rows)
