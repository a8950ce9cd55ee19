"""Files of the service under one data directory (a shared volume when workers run elsewhere).

Layout::

    storage-id                        random id naming this directory's index in Redis
    keys.json                         API keys (hashes only)
    tenants/<tenant>.json             tenant record (webhook signing secret)
    drive-logs/<id>/record.json       accepted drive log: record + unpacked ``log/``
    jobs/<id>/job.json                job record (state, attempts, errors, webhooks); the
                                      folder goes with DELETE /v1/jobs/{id}
    jobs/<id>/result.json             the spec's calibration result
    jobs/<id>/previews/<sensor>.png   LiDAR reprojection, prior above calibrated
    jobs/<id>/previews/<sensor>/<frame>-{prior,calibrated}.png   one panel per frame
    jobs/<id>/losses.json             the optimizer's losses over the run
    jobs/<id>/checkpoints/            one checkpoint per epoch (a retried job resumes)
    vehicles/<tenant>/<vehicle>.json  current calibration and accepted history
    uploads/                          partial uploads and unpacking (removed when done)

Every JSON file is written to a temporary name and renamed, so a reader never sees half a
file; read-modify-write of one record holds an exclusive ``flock`` on its lock file.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import os
import re
import shutil
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TypeVar

from pydantic import BaseModel
from redis import Redis

from service.record_index import PREFIX, RecordIndex
from service.records import DriveLogRecord, JobRecord, TenantRecord, VehicleRecord

M = TypeVar("M", bound=BaseModel)
ID_PATTERN = re.compile(r"^[A-Za-z0-9._-]{1,64}$")


class NotFound(LookupError):
    """A record that does not exist (or belongs to another tenant: the API answers 404)."""


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write to a temporary name, flush to disk, rename: readers see all or nothing."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        Path(tmp).replace(path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json_atomic(path: Path, data: str) -> None:
    write_bytes_atomic(path, data.encode())


@contextlib.contextmanager
def locked(path: Path) -> Iterator[None]:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _check_id(value: str, what: str) -> str:
    # Ids become path components: anything else could walk out of the data directory.
    if not ID_PATTERN.match(value) or value in (".", ".."):
        raise NotFound(f"{what} {value!r} not found")
    return value


def _vehicle_file(vehicle_id: str) -> str:
    """The file of a vehicle: the drive-log format allows ``.`` and ``..`` as vehicle ids, so
    a leading dot is written ``%2E`` (``%`` is never in an id, so no two ids share a file)."""
    if not ID_PATTERN.match(vehicle_id):
        raise NotFound(f"vehicle {vehicle_id!r} not found")
    if vehicle_id.startswith("."):
        vehicle_id = "%2E" + vehicle_id[1:]
    return f"{vehicle_id}.json"


class Storage:
    def __init__(self, root: Path, redis: Redis | None = None) -> None:
        """``redis`` keeps the lists of jobs and drive logs (:mod:`service.record_index`),
        under keys named for this data directory's id; without it (the key commands)
        records are written unlisted, and lists refuse."""
        self.root = Path(root)
        for sub in ("drive-logs", "jobs", "vehicles", "tenants", "uploads"):
            (self.root / sub).mkdir(parents=True, exist_ok=True)
        self._index = None if redis is None else RecordIndex(redis, f"{PREFIX}:{self.storage_id}")

    @functools.cached_property
    def storage_id(self) -> str:
        """A random id made once per data directory: every process that shares the directory
        shares its index, and two directories that share a Redis never mix theirs."""
        path = self.root / "storage-id"
        with contextlib.suppress(FileNotFoundError):
            return path.read_text().strip()
        fd, tmp = tempfile.mkstemp(prefix=".storage-id.", dir=self.root)
        with os.fdopen(fd, "w") as fh:
            fh.write(uuid.uuid4().hex)
            fh.flush()
            os.fsync(fh.fileno())
        with contextlib.suppress(FileExistsError):
            os.link(tmp, path)  # the first process to link wins; the others read its id
        Path(tmp).unlink()
        return path.read_text().strip()

    @property
    def index(self) -> RecordIndex:
        """The record index, rebuilt from the files first where Redis lost it."""
        if self._index is None:
            raise RuntimeError("storage was opened without its record index")
        self._index.ensure_built(self)
        return self._index

    # -- generic -------------------------------------------------------------------------
    @staticmethod
    def _read(path: Path, model: type[M], what: str) -> M:
        try:
            text = path.read_text()
        except FileNotFoundError as exc:
            raise NotFound(f"{what} not found") from exc
        return model.model_validate_json(text)

    @staticmethod
    def _write(path: Path, record: BaseModel) -> None:
        write_json_atomic(path, record.model_dump_json(indent=2))

    # -- paths ---------------------------------------------------------------------------
    @property
    def keys_file(self) -> Path:
        return self.root / "keys.json"

    @property
    def uploads_dir(self) -> Path:
        return self.root / "uploads"

    def drive_log_dir(self, log_id: str) -> Path:
        return self.root / "drive-logs" / _check_id(log_id, "drive log")

    def drive_log_root(self, log_id: str) -> Path:
        return self.drive_log_dir(log_id) / "log"

    def job_dir(self, job_id: str) -> Path:
        return self.root / "jobs" / _check_id(job_id, "job")

    def result_path(self, job_id: str) -> Path:
        return self.job_dir(job_id) / "result.json"

    def previews_dir(self, job_id: str) -> Path:
        return self.job_dir(job_id) / "previews"

    def losses_path(self, job_id: str) -> Path:
        return self.job_dir(job_id) / "losses.json"

    def checkpoint_dir(self, job_id: str) -> Path:
        return self.job_dir(job_id) / "checkpoints"

    def vehicle_path(self, tenant: str, vehicle_id: str) -> Path:
        return self.root / "vehicles" / _check_id(tenant, "tenant") / _vehicle_file(vehicle_id)

    def tenant_path(self, tenant: str) -> Path:
        return self.root / "tenants" / f"{_check_id(tenant, 'tenant')}.json"

    def sweep_uploads(self, older_than_s: float) -> list[Path]:
        """Remove staging folders left by uploads that never finished (an API killed
        mid-upload): those untouched for ``older_than_s``. Returns what was removed."""
        cutoff = time.time() - older_than_s
        gone = []
        for folder in self.uploads_dir.iterdir():
            try:
                if folder.stat().st_mtime < cutoff:
                    shutil.rmtree(folder, ignore_errors=True)
                    gone.append(folder)
            except FileNotFoundError:
                continue
        return gone

    # -- drive logs ----------------------------------------------------------------------
    def upload_dir(self, log_id: str) -> Path:
        """Where a ``validating`` log's upload waits for the validation queue."""
        return self.drive_log_dir(log_id) / "upload"

    def create_drive_log(self, record: DriveLogRecord, staging: Path) -> None:
        """Store a ``validating`` log: its staging folder moves in as its upload, and its
        record is written last."""
        folder = self.drive_log_dir(record.id)
        folder.mkdir(parents=True, exist_ok=False)
        shutil.move(str(staging), str(self.upload_dir(record.id)))
        path = folder / "record.json"
        with locked(path):
            if self._index is not None:
                self._index.log_added(record)
            self._write(path, record)

    def finish_drive_log(
        self, log_id: str, change: Callable[[DriveLogRecord], None], unpacked_root: Path | None
    ) -> DriveLogRecord:
        """End a log's validation: ``unpacked_root`` (a valid log) moves into place, the
        record takes ``change``, and the upload is removed. A log deleted meanwhile raises
        :class:`NotFound` and keeps nothing."""
        folder = self.drive_log_dir(log_id)
        path = folder / "record.json"
        rec = None
        if path.is_file():
            with locked(path):
                if path.is_file():
                    rec = self._read(path, DriveLogRecord, f"drive log {log_id!r}")
                    if unpacked_root is not None:
                        shutil.move(str(unpacked_root), str(folder / "log"))
                    change(rec)
                    if self._index is not None:
                        self._index.log_changed(rec)
                    self._write(path, rec)
        if rec is None:
            shutil.rmtree(folder, ignore_errors=True)
            raise NotFound(f"drive log {log_id!r} not found")
        shutil.rmtree(self.upload_dir(log_id), ignore_errors=True)
        return rec

    def drive_log(self, log_id: str, tenant: str | None = None) -> DriveLogRecord:
        rec = self._read(
            self.drive_log_dir(log_id) / "record.json", DriveLogRecord, f"drive log {log_id!r}"
        )
        if tenant is not None and rec.tenant != tenant:
            raise NotFound(f"drive log {log_id!r} not found")
        return rec

    def scan_drive_logs(self) -> Iterator[DriveLogRecord]:
        """Every drive log's record, read from the files (the index's rebuild)."""
        for path in (self.root / "drive-logs").glob("*/record.json"):
            with contextlib.suppress(OSError, ValueError):
                yield DriveLogRecord.model_validate_json(path.read_text())

    def stored_bytes(self, tenant: str) -> int:
        """Bytes the tenant's drive logs keep in storage (see ``RecordIndex.kept_bytes``)."""
        return self.index.stored_bytes(tenant)

    def repair_log_index(self, log_id: str, keys: list[str]) -> None:
        """Drop ``log_id`` from ``keys`` if its record is gone; under the record's lock, so a
        log being created (entry first, record next) keeps its entry."""
        path = self.drive_log_dir(log_id) / "record.json"
        if path.parent.is_dir():
            with locked(path):
                if path.is_file():
                    return
        self.index.forget(keys, log_id)

    def delete_drive_log(self, log_id: str) -> None:
        folder = self.drive_log_dir(log_id)
        # The record goes first so that a half-deleted log is never listed; under its lock,
        # so that a validation ending now finds it gone instead of moving a log in.
        path = folder / "record.json"
        with locked(path):
            rec = None
            with contextlib.suppress(NotFound):
                rec = self._read(path, DriveLogRecord, f"drive log {log_id!r}")
            path.unlink(missing_ok=True)
            if rec is not None and self._index is not None:
                self._index.log_removed(rec)
        shutil.rmtree(folder, ignore_errors=True)

    # -- jobs ----------------------------------------------------------------------------
    def create_job(self, record: JobRecord) -> None:
        path = self.job_dir(record.id) / "job.json"
        with locked(path):
            if path.exists():
                raise FileExistsError(f"job {record.id} exists")
            if self._index is not None:
                self._index.job_added(record)
            self._write(path, record)

    def job(self, job_id: str, tenant: str | None = None) -> JobRecord:
        rec = self._read(self.job_dir(job_id) / "job.json", JobRecord, f"job {job_id!r}")
        if tenant is not None and rec.tenant != tenant:
            raise NotFound(f"job {job_id!r} not found")
        return rec

    def delete_job(self, job_id: str, check: Callable[[JobRecord], None]) -> None:
        """Remove a job's record, result, previews, losses and checkpoints; ``check`` sees
        the record under its lock first and may raise to keep it."""
        folder = self.job_dir(job_id)
        path = folder / "job.json"
        with locked(path):
            rec = self._read(path, JobRecord, f"job {job_id!r}")
            check(rec)
            # The record goes first: a half-deleted job is never listed or served.
            path.unlink()
            if self._index is not None:
                self._index.job_removed(rec)
        shutil.rmtree(folder, ignore_errors=True)

    def update_job(self, job_id: str, change: Callable[[JobRecord], None]) -> JobRecord:
        path = self.job_dir(job_id) / "job.json"
        with locked(path):
            rec = self._read(path, JobRecord, f"job {job_id!r}")
            before = rec.state
            change(rec)
            moved = rec.state is not before and self._index is not None
            if moved:
                self._index.job_entering(rec, rec.state)  # type: ignore[union-attr]
            self._write(path, rec)
            if moved:
                self._index.job_left(rec, before)  # type: ignore[union-attr]
            return rec

    def has_job(self, job_id: str) -> bool:
        return (self.job_dir(job_id) / "job.json").is_file()

    def scan_jobs(self) -> Iterator[JobRecord]:
        """Every job's record, read from the files (retention, the index's rebuild)."""
        for path in (self.root / "jobs").glob("*/job.json"):
            with contextlib.suppress(OSError, ValueError):
                yield JobRecord.model_validate_json(path.read_text())

    def repair_job_index(self, job_id: str, keys: list[str]) -> None:
        """Drop ``job_id`` from those of ``keys`` that no longer hold it: all of them if its
        record is gone, a state's key it has left. Under the record's lock, so an entry a
        writer has made for the record it is about to write stays."""
        index = self.index
        path = self.job_dir(job_id) / "job.json"
        rec = None
        if path.parent.is_dir():
            with locked(path):
                with contextlib.suppress(NotFound):
                    rec = self._read(path, JobRecord, f"job {job_id!r}")
                if rec is not None:
                    keep = index.jobs_key(rec.tenant, state=rec.state)[0]
                    index.forget([k for k in keys if ":jobs:state:" in k and k != keep], job_id)
                    return
        index.forget(keys, job_id)

    # -- vehicles ------------------------------------------------------------------------
    def vehicle(self, tenant: str, vehicle_id: str) -> VehicleRecord:
        path = self.vehicle_path(tenant, vehicle_id)
        try:
            return self._read(path, VehicleRecord, f"vehicle {vehicle_id!r}")
        except NotFound:
            return VehicleRecord(vehicle_id=vehicle_id, tenant=tenant)

    def update_vehicle(
        self, tenant: str, vehicle_id: str, change: Callable[[VehicleRecord], None]
    ) -> VehicleRecord:
        path = self.vehicle_path(tenant, vehicle_id)
        with locked(path):
            rec = self.vehicle(tenant, vehicle_id)
            change(rec)
            self._write(path, rec)
            return rec

    # -- tenants -------------------------------------------------------------------------
    def tenant(self, tenant: str) -> TenantRecord:
        return self._read(self.tenant_path(tenant), TenantRecord, f"tenant {tenant!r}")

    def update_tenant(self, tenant: str, change: Callable[[TenantRecord], None]) -> TenantRecord:
        path = self.tenant_path(tenant)
        with locked(path):
            rec = self._read(path, TenantRecord, f"tenant {tenant!r}")
            change(rec)
            self._write(path, rec)
            return rec

    def ensure_tenant(self, tenant: str, make: Callable[[], TenantRecord]) -> TenantRecord:
        path = self.tenant_path(tenant)
        with locked(path):
            try:
                return self.tenant(tenant)
            except NotFound:
                rec = make()
                self._write(path, rec)
                return rec
