"""Drive-log uploads: streamed to disk under a size cap, unpacked safely, validated whole.

Nothing of a refused upload is kept: the partial file and the unpacked folder live in one
staging folder under ``uploads/`` that is removed whatever happens.
"""

from __future__ import annotations

import hashlib
import secrets
import shutil
import tempfile
from collections.abc import AsyncIterator
from dataclasses import asdict, dataclass
from pathlib import Path

from service.records import DriveLogRecord, LogSummaryOut, utcnow
from service.storage import Storage
from service.tenant_limits import check_stored
from soac.log import ArchiveError, ArchiveLimits, unpack_archive, validate_log
from soac.log.archive import unpack_safely
from soac.log.problems import Problem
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


def accept_upload(
    storage: Storage,
    staged: Staged,
    tenant: str,
    limits: ArchiveLimits,
    time_bound_s: float,
    bag: BagOptions | None = None,
    log_id: str | None = None,
    max_stored_bytes: int | None = None,
) -> DriveLogRecord:
    """Unpack (or, for a recording, convert) and validate a staged upload; on success the
    log moves into storage, as ``log_id`` when given (one an Idempotency-Key reserved).

    Raises:
        UploadRejected: the upload is no valid drive log.
        TooMany: the tenant's stored logs, with this one, pass ``max_stored_bytes``.
    """
    try:
        if staged.size == 0:
            raise UploadRejected("empty upload", [Problem("body", "no archive was sent")])
        used = storage.stored_bytes(tenant) if max_stored_bytes is not None else 0
        if max_stored_bytes is not None:
            check_stored(tenant, used, 0, max_stored_bytes)  # full already: nothing unpacked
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
        log = report.log
        stored = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
        if max_stored_bytes is not None:
            check_stored(tenant, used, stored, max_stored_bytes)
        s = summarize(log)
        record = DriveLogRecord(
            id=log_id or new_log_id(),
            tenant=tenant,
            name=log.name,
            vehicle_id=log.manifest.vehicle_id,
            reference_sensor=log.reference,
            size_bytes=staged.size,
            stored_bytes=stored,
            created_at=utcnow(),
            summary=LogSummaryOut.model_validate(asdict(s)),
            warnings=[str(p) for p in report.warnings],
        )
        storage.save_drive_log(record, root)
        return record
    finally:
        staged.discard()
