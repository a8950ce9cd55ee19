"""The validation task on a real storage folder and Redis: a stored upload ends ``ready`` or
``invalid``, never ``validating`` for ever, and running it twice changes nothing."""

from __future__ import annotations

import shutil
from datetime import UTC, datetime
from pathlib import Path

import pytest
from redis import Redis

from service.metrics import UPLOADS_KEY
from service.records import DriveLogRecord, DriveLogState
from service.storage import Storage
from soac.log import pack_directory
from tests.helpers import write_tiny_log
from worker.validation import validate_drive_log


@pytest.fixture
def storage(tmp_path: Path, redis_url: str, monkeypatch: pytest.MonkeyPatch) -> Storage:
    monkeypatch.setenv("SOAC_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.setenv("SOAC_REDIS_URL", redis_url)
    return Storage(tmp_path / "data")


def _stored(storage: Storage, tmp_path: Path, log_id: str) -> None:
    """An upload as the API leaves it: its archive in the log's folder, ``validating``."""
    staging = tmp_path / f"staging-{log_id}"
    staging.mkdir()
    archive = pack_directory(write_tiny_log(tmp_path / f"log-{log_id}"), staging / "archive.tar.gz")
    storage.create_drive_log(
        DriveLogRecord(
            id=log_id,
            tenant="acme",
            state=DriveLogState.validating,
            size_bytes=archive.stat().st_size,
            created_at=datetime.now(UTC),
        ),
        staging,
    )


def test_a_valid_upload_becomes_ready_once(
    storage: Storage, tmp_path: Path, redis_url: str
) -> None:
    conn = Redis.from_url(redis_url)
    uploads = int(conn.get(UPLOADS_KEY) or 0)
    _stored(storage, tmp_path, "log_ok")
    assert validate_drive_log("log_ok") == "ready"
    rec = storage.drive_log("log_ok")
    assert rec.state is DriveLogState.ready and rec.summary is not None and rec.validated_at
    assert rec.name and rec.reference_sensor and rec.stored_bytes
    assert (storage.drive_log_root("log_ok") / "manifest.json").is_file()
    assert not storage.upload_dir("log_ok").exists()
    assert int(conn.get(UPLOADS_KEY) or 0) == uploads + 1
    # A task run twice (a retry after its worker died) leaves the log as it is.
    assert validate_drive_log("log_ok") == "ready"
    assert storage.drive_log("log_ok") == rec
    assert int(conn.get(UPLOADS_KEY) or 0) == uploads + 1
    conn.close()


def test_a_log_deleted_before_its_validation_is_gone(storage: Storage, tmp_path: Path) -> None:
    _stored(storage, tmp_path, "log_del")
    storage.delete_drive_log("log_del")
    assert validate_drive_log("log_del") == "gone"
    assert not storage.drive_log_dir("log_del").exists()


def test_an_upload_whose_archive_is_lost_ends_invalid(storage: Storage, tmp_path: Path) -> None:
    _stored(storage, tmp_path, "log_lost")
    shutil.rmtree(storage.upload_dir("log_lost"))
    assert validate_drive_log("log_lost") == "invalid"
    rec = storage.drive_log("log_lost")
    assert rec.state is DriveLogState.invalid and rec.problems[0].where == "archive"


def test_a_failure_of_the_validator_ends_the_log_invalid_saying_so(
    storage: Storage, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(*args: object, **kwargs: object) -> None:
        raise RuntimeError("out of file handles")

    monkeypatch.setattr("service.uploads.validate_log", broken)
    _stored(storage, tmp_path, "log_broken")
    assert validate_drive_log("log_broken") == "invalid"
    rec = storage.drive_log("log_broken")
    assert rec.problems[0].message == (
        "the service failed to validate it (RuntimeError); it is logged"
    )
    assert "file handles" not in rec.model_dump_json()  # internals stay in the log
    assert not storage.upload_dir("log_broken").exists()
