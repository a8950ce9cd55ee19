"""What the commands share: the console, errors that end a command, opening logs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rich.console import Console

from soac.log import ArchiveError, DriveLog, DriveLogError, read_log
from soac.log.validate import DEFAULT_TIME_BOUND_S

# soft_wrap: a line (a path, an error naming a field) is never broken at the console's
# width; scripts grep the output, and off a terminal that width is a guessed 80 columns.
console = Console(highlight=False, soft_wrap=True)
err_console = Console(stderr=True, highlight=False, soft_wrap=True)


class CommandError(Exception):
    """Ends a command with a message on stderr and exit status 1 (or ``code``)."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


def open_log(path: str | Path, time_bound_s: float = DEFAULT_TIME_BOUND_S) -> DriveLog:
    """``time_bound_s``: 0 for a calibration, which drops the frames its own time-offset
    reach leaves outside the trajectory (:meth:`DriveLog.covered`)."""
    try:
        return read_log(Path(path), time_bound_s)
    except (DriveLogError, ArchiveError) as exc:
        raise CommandError(f"{path}: {exc}") from exc


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError as exc:
        raise CommandError(f"--size {text!r}: expected WIDTHxHEIGHT, e.g. 320x192") from exc
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise CommandError(f"--size {text!r}: width and height must be 16 to 8192")
    return w, h


_VERDICT_STYLE = {"ok": "green", "review": "yellow", "unreliable": "red"}


def print_verdicts(result: dict[str, Any]) -> None:
    """The trust verdict per sensor, its 1σ uncertainty and its decisive reason."""
    if "verdict" not in result:
        return
    style = _VERDICT_STYLE.get(result["verdict"], "white")
    console.print(f"verdict: [{style}]{result['verdict']}[/]")
    for sid, s in result["sensors"].items():
        q = s.get("quality") or {}
        if "verdict" not in q or sid == result.get("reference_sensor"):
            continue
        u = q.get("uncertainty") or {}

        def f(v: float | None, unit: str) -> str:
            return "–" if v is None else f"{v:.2g}{unit}"

        sigma = (
            f"σ {f(u.get('rotation_deg'), '°')} {f(u.get('translation_cm'), 'cm')} "
            f"{f(u.get('time_ms'), 'ms')}"
        )
        style = _VERDICT_STYLE.get(q["verdict"], "white")
        console.print(
            f"  {sid}: [{style}]{q['verdict']}[/] ({sigma}) {q['reasons'][0]}", soft_wrap=True
        )
    for w in result.get("warnings") or []:
        console.print(f"  [yellow]warning[/]: {w}", soft_wrap=True)
