"""What the commands share: the console, errors that end a command, opening logs."""

from __future__ import annotations

from pathlib import Path

from rich.console import Console

from soac.log import ArchiveError, DriveLog, DriveLogError, read_log

console = Console(highlight=False)
err_console = Console(stderr=True, highlight=False)


class CommandError(Exception):
    """Ends a command with a message on stderr and exit status 1 (or ``code``)."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


def open_log(path: str | Path) -> DriveLog:
    try:
        return read_log(Path(path))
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
