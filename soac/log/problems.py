"""Problems found in a drive log, each naming the field or the file and row it concerns."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pydantic import ValidationError

from soac.log.schema import CROSS_FIELD_MARK

Severity = Literal["error", "warning"]


@dataclass(frozen=True)
class Problem:
    where: str
    """``sensors[2].intrinsics.fx``, ``sensors/cam_left/frames.csv:14``, ``manifest.json``…"""
    message: str
    severity: Severity = "error"

    def __str__(self) -> str:
        return f"{self.severity}: {self.where}: {self.message}"

    def as_dict(self) -> dict[str, str]:
        return {"where": self.where, "message": self.message, "severity": self.severity}


class DriveLogError(ValueError):
    """A drive log that breaks the spec; ``problems`` lists every error found."""

    def __init__(self, problems: list[Problem]) -> None:
        self.problems = [p for p in problems if p.severity == "error"]
        lines = "\n".join(f"  {p.where}: {p.message}" for p in self.problems)
        super().__init__(f"invalid drive log ({len(self.problems)} problems):\n{lines}")


_UNION_TAGS = {"camera", "lidar"}


def format_loc(loc: tuple[int | str, ...], prefix: str = "") -> str:
    """``('sensors', 2, 'camera', 'intrinsics', 'fx')`` to ``sensors[2].intrinsics.fx``."""
    out = prefix
    prev: int | str | None = None
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif isinstance(prev, int) and part in _UNION_TAGS:
            # pydantic names the discriminated-union branch; the spec's path does not.
            pass
        else:
            out += f".{part}" if out else str(part)
        prev = part
    return out or "manifest.json"


def problems_from_validation_error(exc: ValidationError, prefix: str = "") -> list[Problem]:
    problems: list[Problem] = []
    for err in exc.errors(include_url=False):
        msg = str(err.get("msg", ""))
        ctx_error = (err.get("ctx") or {}).get("error")
        text = str(ctx_error) if ctx_error is not None else msg.removeprefix("Value error, ")
        if text.startswith(CROSS_FIELD_MARK):
            for line in text[len(CROSS_FIELD_MARK) :].splitlines():
                where, _, message = line.partition(": ")
                problems.append(Problem(f"{prefix}{where}", message))
            continue
        where = format_loc(tuple(err["loc"]), prefix)
        if err.get("type") == "missing":
            text = "field required"
        problems.append(Problem(where, text))
    return problems
