"""Drive-log uploads: streamed to disk under a size cap, unpacked safely, validated whole.

Nothing of a refused upload is kept: the partial file and the unpacked folder live in one
staging folder under ``uploads/`` that is removed whatever happens.
"""

from __future__ import annotations

import hashlib
import secrets
import shutil
import tempfile
from collections.abc import AsyncIterator, Callable
from dataclasses import asdict, dataclass
from pathlib import Path

from service.records import DriveLogRecord, DriveLogState, LogProblem, LogSummaryOut, utcnow
from service.storage import Storage
from service.tenant_limits import TooMany, check_stored
from soac.log import ArchiveError, ArchiveLimits, unpack_archive, validate_log
from soac.log.archive import unpack_safely
from soac.log.problems import Problem
from soac.log.validate import ValidationReport
from soac.summary import summarize


class UploadTooLarge(Exception):
    def __init__(self, limit: int) -> None:
        super().__init__(f"drive-log archive exceeds the upload limit of {limit} bytes")
        self.limit = limit


class UploadRejected(Exception):
    """The archive or the log in it is not acceptable; ``problems`` lists every reason."""

    def __init__(self, message: str, problems: list[Problem]) -> None:
        super().__init__(message)
        self.problems = problems


@dataclass
class Staged:
    folder: Path
    archive: Path
    size: int
    sha256: str
    """Of the bytes received (for an upload's Idempotency-Key)."""

    def discard(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


def _suffix(content_type: str | None, head: bytes) -> str:
    # The unpacker sniffs zip by content; tar and tar.gz are told apart by tarfile itself.
    if head.startswith(b"#ROSBAG"):
        return ".bag"
    if head.startswith(b"\x89MCAP"):
        return ".mcap"
    if head.startswith(b"\x1f\x8b"):
        return ".tar.gz"
    # "application/gzip" ends in "zip" too: only the zip types name a zip.
    ctype = (content_type or "").split(";")[0].strip().lower()
    if head.startswith(b"PK\x03\x04") or ctype in (
        "application/zip",
        "application/x-zip-compressed",
    ):
        return ".zip"
    return ".tar"


async def stage_upload(
    storage: Storage, chunks: AsyncIterator[bytes], content_type: str | None, limit: int
) -> Staged:
    """Write the request body to a staging file, counting bytes as they arrive."""
    folder = Path(tempfile.mkdtemp(prefix="upload-", dir=storage.uploads_dir))
    part = folder / "archive.part"
    size = 0
    head = b""
    digest = hashlib.sha256()
    try:
        with part.open("wb") as fh:
            async for chunk in chunks:
                size += len(chunk)
                if size > limit:
                    raise UploadTooLarge(limit)
                if len(head) < 16:
                    head += chunk[:16]
                digest.update(chunk)
                fh.write(chunk)
        archive = folder / f"archive{_suffix(content_type, head)}"
        part.rename(archive)
        return Staged(folder, archive, size, digest.hexdigest())
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise


@dataclass
class BagOptions:
    """How to read a recording (``?source=bag``): the topics ``soac convert bag`` takes."""

    reference_camera: str
    cameras: tuple[str, ...] = ()
    lidars: tuple[str, ...] = ()
    odometry: str | None = None
    world_frame: str | None = None
    base_frame: str | None = None
    deskew: bool = True
    """Deskew clouds that carry per-point times (``soac convert bag --no-deskew`` unsets)."""


def _bag_path(staged: Staged, limits: ArchiveLimits) -> Path:
    """The recording inside the upload: the file itself (ROS 1 ``.bag``, ``.mcap``), or
    the one ROS 2 bag folder (``metadata.yaml``) or bag file inside an archive."""
    if staged.archive.suffix in (".bag", ".mcap"):
        return staged.archive
    dest = staged.folder / "recording"
    try:
        unpack_safely(staged.archive, dest, limits)
    except ArchiveError as exc:
        raise UploadRejected(str(exc), [Problem("archive", str(exc))]) from exc
    found = [p.parent for p in dest.rglob("metadata.yaml")]
    found += [p for p in dest.rglob("*") if p.suffix in (".bag", ".mcap") and p.is_file()
              and not (p.parent / "metadata.yaml").exists()]  # fmt: skip
    if len(found) != 1:
        msg = f"the archive holds {len(found)} recordings; send exactly one"
        raise UploadRejected(msg, [Problem("archive", msg)])
    return found[0]


def _convert_bag(staged: Staged, options: BagOptions, limits: ArchiveLimits) -> Path:
    from soac.convert.bag import convert_bag
    from soac.convert.common import ConvertError

    source = _bag_path(staged, limits)
    out = staged.folder / "unpacked"
    try:
        convert_bag(
            source, out, options.reference_camera, options.cameras, options.lidars,
            options.odometry, options.base_frame, options.world_frame, name="uploaded-bag",
            deskew=options.deskew,
        )  # fmt: skip
    except ConvertError as exc:
        raise UploadRejected(str(exc), [Problem("recording", str(exc))]) from exc
    return out


def new_log_id() -> str:
    return "log_" + secrets.token_hex(8)


def validate_stored(
    storage: Storage,
    log_id: str,
    limits: ArchiveLimits,
    time_bound_s: float,
    bag: BagOptions | None = None,
    max_stored_bytes: int | None = None,
) -> DriveLogRecord:
    """The validation queue's work on a ``validating`` log: unpack (or, for a recording,
    convert) its upload and validate it whole; the log becomes ``ready``, or ``invalid``
    with every problem found, and its upload is removed either way. A log that is no longer
    ``validating`` (a task run twice) is returned as it is.

    Raises:
        NotFound: the log was deleted before or while it was validated.
    """
    rec = storage.drive_log(log_id)
    if rec.state is not DriveLogState.validating:
        return rec
    folder = storage.upload_dir(log_id)
    archive = next(iter(sorted(folder.glob("archive*"))), folder / "archive")
    staged = Staged(folder, archive, rec.size_bytes, "")
    try:
        root, report = _unpacked_and_checked(staged, limits, time_bound_s, bag)
        stored = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
        if max_stored_bytes is not None:
            used = storage.stored_bytes(rec.tenant) - rec.size_bytes  # without this upload
            check_stored(rec.tenant, used, stored, max_stored_bytes)
    except UploadRejected as exc:
        return storage.finish_drive_log(log_id, _refused(str(exc), exc.problems), None)
    except TooMany as exc:
        limit = [Problem("tenant", str(exc))]
        return storage.finish_drive_log(log_id, _refused(str(exc), limit), None)
    assert report.log is not None
    log = report.log
    summary = LogSummaryOut.model_validate(asdict(summarize(log)))

    def valid(r: DriveLogRecord) -> None:
        r.state = DriveLogState.ready
        r.name, r.vehicle_id, r.reference_sensor = log.name, log.manifest.vehicle_id, log.reference
        r.stored_bytes, r.summary, r.validated_at = stored, summary, utcnow()
        r.warnings = [str(p) for p in report.warnings]

    return storage.finish_drive_log(log_id, valid, root)


def _refused(message: str, problems: list[Problem]) -> Callable[[DriveLogRecord], None]:
    def invalid(r: DriveLogRecord) -> None:
        r.state, r.validated_at = DriveLogState.invalid, utcnow()
        r.problems = [LogProblem(**p.as_dict()) for p in problems] or [
            LogProblem(where="upload", message=message)
        ]

    return invalid


def _unpacked_and_checked(
    staged: Staged, limits: ArchiveLimits, time_bound_s: float, bag: BagOptions | None
) -> tuple[Path, ValidationReport]:
    """The log root of a staged upload and its validation report, or :class:`UploadRejected`
    naming every problem."""
    if bag is not None:
        root = _convert_bag(staged, bag, limits)
    else:
        try:
            root = unpack_archive(staged.archive, staged.folder / "unpacked", limits)
        except ArchiveError as exc:
            raise UploadRejected(str(exc), [Problem("archive", str(exc))]) from exc
    report = validate_log(root, time_bound_s, decode=True)
    if report.log is None:
        raise UploadRejected(
            f"drive log has {len(report.errors)} error(s)", report.errors + report.warnings
        )
    return root, report
