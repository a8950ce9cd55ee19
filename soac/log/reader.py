"""Opening a drive log from a folder or an archive."""

from __future__ import annotations

import tempfile
from pathlib import Path

from soac.log.archive import ArchiveLimits, is_archive, unpack_archive
from soac.log.drivelog import DriveLog
from soac.log.problems import DriveLogError
from soac.log.validate import DEFAULT_TIME_BOUND_S, ValidationReport, validate_log


def _unpacked(
    path: Path, limits: ArchiveLimits | None
) -> tuple[Path, tempfile.TemporaryDirectory[str]]:
    tmp = tempfile.TemporaryDirectory(prefix="soac-log-")
    try:
        root = unpack_archive(path, Path(tmp.name) / "log", limits)
    except BaseException:
        tmp.cleanup()
        raise
    return root, tmp


def check_log(
    path: Path,
    time_bound_s: float = DEFAULT_TIME_BOUND_S,
    decode: bool = True,
    limits: ArchiveLimits | None = None,
) -> ValidationReport:
    """Validate a folder or an archive. An archive is unpacked (safely) to a temporary folder;
    the report's log, if any, owns that folder until it is closed."""
    path = Path(path)
    if not is_archive(path):
        return validate_log(path, time_bound_s, decode)
    root, tmp = _unpacked(path, limits)
    report = validate_log(root, time_bound_s, decode)
    if report.log is not None:
        report.log._tmp = tmp
    else:
        tmp.cleanup()
    return report


def read_log(
    path: Path,
    time_bound_s: float = DEFAULT_TIME_BOUND_S,
    decode: bool = False,
    limits: ArchiveLimits | None = None,
) -> DriveLog:
    """Open a valid drive log or raise :class:`DriveLogError` listing every problem.

    ``decode`` defaults to header-only image checks here: the images are decoded when used.
    """
    report = check_log(path, time_bound_s, decode, limits)
    if report.log is None:
        raise DriveLogError(report.problems)
    return report.log
