"""Storage: tenant-scoped records, ids that cannot walk out, atomic updates."""

from __future__ import annotations

import os
import tempfile
import threading
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from redis import Redis

from service.auth import AuthError, KeyRing, create_key, read_keys
from service.records import (
    DriveLogRecord,
    DriveLogState,
    JobRecord,
    JobState,
    LogSummaryOut,
    TenantRecord,
)
from service.storage import NotFound, Storage, locked, write_bytes_atomic, write_json_atomic
from tests.service.conftest import indexed, job_record


def _job(job_id: str, tenant: str = "acme") -> JobRecord:
    return job_record(job_id, tenant)


def _job_ids(st: Storage, tenant: str) -> list[str]:
    return st.index.ids(st.index.jobs_key(tenant))


def _log_ids(st: Storage, tenant: str) -> list[str]:
    return st.index.ids(st.index.logs_key(tenant))


def test_jobs_are_scoped_to_their_tenant(tmp_path: Path, redis: Redis) -> None:
    st = indexed(tmp_path, redis)
    st.create_job(_job("job_a"))
    assert st.job("job_a", "acme").id == "job_a"
    with pytest.raises(NotFound):
        st.job("job_a", "other")
    assert _job_ids(st, "other") == []
    with pytest.raises(FileExistsError):
        st.create_job(_job("job_a"))


@pytest.mark.parametrize("bad", ["..", "../x", "a/b", "", "x" * 65, "a b"])
def test_ids_cannot_name_paths(tmp_path: Path, bad: str) -> None:
    st = Storage(tmp_path)
    with pytest.raises(NotFound):
        st.job(bad)
    with pytest.raises(NotFound):
        st.drive_log_dir(bad)


def test_concurrent_updates_are_not_lost(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    st.create_job(_job("job_c"))

    def bump() -> None:
        for _ in range(25):
            st.update_job("job_c", lambda r: setattr(r, "attempts", r.attempts + 1))

    threads = [threading.Thread(target=bump) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    rec = st.job("job_c")
    assert rec.attempts == 100 and rec.state is JobState.queued
    assert not list((tmp_path / "jobs" / "job_c").glob(".job.json.*"))


def test_keys_are_stored_hashed_and_resolve_to_their_tenant(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    ring = KeyRing(st.keys_file)
    key_a = create_key(st, "acme")
    key_b = create_key(st, "beta")
    assert key_a not in st.keys_file.read_text()
    assert [k.tenant for k in read_keys(st.keys_file)] == ["acme", "beta"]
    assert ring.tenant_of(key_a) == "acme"
    assert ring.tenant_of(key_b) == "beta"
    key_c = create_key(st, "acme")  # made while "serving": the ring re-reads the file
    assert ring.tenant_of(key_c) == "acme"
    for bad in ("nope", key_a[:-1] + ("A" if key_a[-1] != "A" else "B"), "soac_zz_top"):
        with pytest.raises(AuthError):
            ring.tenant_of(bad)
    assert st.tenant("acme").webhook_secret.startswith("whsec_")
    with pytest.raises(ValueError, match="tenant"):
        create_key(st, "../evil")


@pytest.mark.parametrize("vehicle_id", [".", "..", "...", ".hidden"])
def test_every_vehicle_id_the_format_allows_is_stored_inside_its_tenant(
    tmp_path: Path, vehicle_id: str
) -> None:
    st = Storage(tmp_path)
    st.update_vehicle("acme", vehicle_id, lambda v: v.history.clear())
    folder = tmp_path / "vehicles" / "acme"
    assert [p.parent for p in folder.iterdir() if p.suffix == ".json"] == [folder]
    assert st.vehicle("acme", vehicle_id).vehicle_id == vehicle_id
    # Distinct ids keep distinct files: "." and ".." are not one vehicle.
    other = "." if vehicle_id != "." else ".."
    assert st.vehicle_path("acme", other) != st.vehicle_path("acme", vehicle_id)
    with pytest.raises(NotFound):
        st.vehicle_path("acme", "../acme")


def test_staging_left_by_unfinished_uploads_is_swept(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    old = st.uploads_dir / "upload-old"
    fresh = st.uploads_dir / "upload-fresh"
    for folder in (old, fresh):
        folder.mkdir()
        (folder / "archive.part").write_bytes(b"x" * 10)
    day_ago = time.time() - 2 * 24 * 3600
    os.utime(old, (day_ago, day_ago))
    assert st.sweep_uploads(24 * 3600) == [old]
    assert not old.exists() and (fresh / "archive.part").exists()


def _log_record(log_id: str, tenant: str = "acme", minutes: int = 0) -> DriveLogRecord:
    summary = LogSummaryOut(
        sensors=[],
        duration_s=1.0,
        trajectory_span_s=1.0,
        trajectory_poses=2,
        coverage=1.0,
        distance_m=1.0,
        mean_speed_mps=1.0,
        speed_variation=0.0,
        heading_change_deg=0.0,
        has_ground_truth=False,
    )
    return DriveLogRecord(
        id=log_id,
        tenant=tenant,
        name="drive",
        vehicle_id="veh-1",
        reference_sensor="cam",
        size_bytes=10,
        created_at=datetime(2026, 1, 1, tzinfo=UTC) + timedelta(minutes=minutes),
        summary=summary,
    )


def _save(st: Storage, record: DriveLogRecord, root: Path) -> None:
    """A log stored as the service stores one: uploaded (``validating``), then validated."""
    staging = root.parent / f"{root.name}-upload"
    staging.mkdir()
    (staging / "archive.tar").write_bytes(b"tar")
    st.create_drive_log(
        record.model_copy(update={"state": DriveLogState.validating, "summary": None}), staging
    )

    def validated(r: DriveLogRecord) -> None:
        r.state, r.summary = DriveLogState.ready, record.summary

    st.finish_drive_log(record.id, validated, root)


def _unpacked(tmp_path: Path, name: str) -> Path:
    root = tmp_path / "staging" / name
    root.mkdir(parents=True)
    (root / "manifest.json").write_text("{}")
    return root


def test_the_layout_is_made_on_start(tmp_path: Path) -> None:
    st = Storage(tmp_path / "data")
    for sub in ("drive-logs", "jobs", "vehicles", "tenants", "uploads"):
        assert (tmp_path / "data" / sub).is_dir()
    assert st.keys_file == tmp_path / "data" / "keys.json"
    assert st.uploads_dir == tmp_path / "data" / "uploads"
    assert st.drive_log_root("log_1") == tmp_path / "data" / "drive-logs" / "log_1" / "log"
    job = tmp_path / "data" / "jobs" / "job_1"
    assert st.result_path("job_1") == job / "result.json"
    assert st.previews_dir("job_1") == job / "previews"
    assert st.losses_path("job_1") == job / "losses.json"
    assert st.checkpoint_dir("job_1") == job / "checkpoints"
    assert st.tenant_path("acme") == tmp_path / "data" / "tenants" / "acme.json"
    assert (
        st.vehicle_path("acme", "veh-1") == tmp_path / "data" / "vehicles" / "acme" / "veh-1.json"
    )


def test_a_saved_drive_log_is_its_tenants_alone_newest_first(tmp_path: Path, redis: Redis) -> None:
    st = indexed(tmp_path / "data", redis)
    _save(st, _log_record("log_a", minutes=0), _unpacked(tmp_path, "a"))
    _save(st, _log_record("log_b", minutes=5), _unpacked(tmp_path, "b"))
    _save(st, _log_record("log_c", tenant="beta"), _unpacked(tmp_path, "c"))
    assert (st.drive_log_root("log_a") / "manifest.json").read_text() == "{}"
    assert not (tmp_path / "staging" / "a").exists()
    assert st.drive_log("log_a").id == "log_a"
    assert st.drive_log("log_a", "acme").tenant == "acme"
    with pytest.raises(NotFound, match="drive log 'log_a' not found"):
        st.drive_log("log_a", "beta")
    with pytest.raises(NotFound, match="drive log 'log_z' not found"):
        st.drive_log("log_z")
    assert _log_ids(st, "acme") == ["log_b", "log_a"]
    assert _log_ids(st, "beta") == ["log_c"]
    assert st.index.ids(st.index.logs_key("acme", "veh-1")) == ["log_b", "log_a"]
    assert st.stored_bytes("acme") == 20
    with pytest.raises(FileExistsError):
        _save(st, _log_record("log_a"), _unpacked(tmp_path, "again"))
    assert not st.upload_dir("log_a").exists()  # validated: its upload is gone


def test_a_validating_log_is_listed_and_an_invalid_one_keeps_only_its_record(
    tmp_path: Path, redis: Redis
) -> None:
    st = indexed(tmp_path / "data", redis)
    staging = tmp_path / "staging"
    staging.mkdir()
    (staging / "archive.tar").write_bytes(b"tar")
    waiting = _log_record("log_v").model_copy(
        update={"state": DriveLogState.validating, "summary": None}
    )
    st.create_drive_log(waiting, staging)
    assert not staging.exists() and (st.upload_dir("log_v") / "archive.tar").is_file()
    assert _log_ids(st, "acme") == ["log_v"] and st.stored_bytes("acme") == 10

    def refused(r: DriveLogRecord) -> None:
        r.state = DriveLogState.invalid

    assert st.finish_drive_log("log_v", refused, None).state == "invalid"
    assert _log_ids(st, "acme") == ["log_v"] and st.stored_bytes("acme") == 0
    assert sorted(p.name for p in st.drive_log_dir("log_v").iterdir() if p.suffix != ".lock") == [
        "record.json"
    ]


def test_a_log_deleted_while_it_validates_stays_deleted(tmp_path: Path, redis: Redis) -> None:
    st = indexed(tmp_path / "data", redis)
    staging = tmp_path / "staging"
    staging.mkdir()
    st.create_drive_log(
        _log_record("log_d").model_copy(update={"state": DriveLogState.validating}), staging
    )
    st.delete_drive_log("log_d")
    with pytest.raises(NotFound):
        st.finish_drive_log("log_d", lambda r: None, _unpacked(tmp_path, "d"))
    assert not st.drive_log_dir("log_d").exists()
    assert _log_ids(st, "acme") == [] and st.stored_bytes("acme") == 0


def test_an_unfinished_or_unreadable_drive_log_is_not_scanned(tmp_path: Path) -> None:
    st = Storage(tmp_path / "data")
    _save(st, _log_record("log_a"), _unpacked(tmp_path, "a"))
    (tmp_path / "data" / "drive-logs" / "log_half").mkdir()  # no record.json yet
    bad = tmp_path / "data" / "drive-logs" / "log_bad"
    bad.mkdir()
    (bad / "record.json").write_text("{not json")
    (tmp_path / "data" / "drive-logs" / "log_odd" / "record.json").mkdir(parents=True)
    assert [r.id for r in st.scan_drive_logs()] == ["log_a"]


def test_a_deleted_drive_log_is_gone_with_its_files(tmp_path: Path, redis: Redis) -> None:
    st = indexed(tmp_path / "data", redis)
    _save(st, _log_record("log_a"), _unpacked(tmp_path, "a"))
    _save(st, _log_record("log_b"), _unpacked(tmp_path, "b"))
    st.delete_drive_log("log_a")
    assert not st.drive_log_dir("log_a").exists()
    assert _log_ids(st, "acme") == ["log_b"]
    assert st.index.ids(st.index.logs_key("acme", "veh-1")) == ["log_b"]
    assert st.stored_bytes("acme") == 10
    st.delete_drive_log("log_a")  # deleting twice is not an error


def test_jobs_are_listed_newest_first_per_tenant(tmp_path: Path, redis: Redis) -> None:
    st = indexed(tmp_path, redis)
    base = datetime(2026, 1, 1, tzinfo=UTC)
    for i, (job_id, tenant) in enumerate([("job_a", "acme"), ("job_b", "beta"), ("job_c", "acme")]):
        rec = _job(job_id, tenant)
        rec.created_at = base + timedelta(minutes=i)
        st.create_job(rec)
    (tmp_path / "jobs" / "job_bad").mkdir()
    (tmp_path / "jobs" / "job_bad" / "job.json").write_text("[]")
    assert _job_ids(st, "acme") == ["job_c", "job_a"]
    assert _job_ids(st, "beta") == ["job_b"]
    assert sorted(j.id for j in st.scan_jobs() if j.tenant) == ["job_a", "job_b", "job_c"]
    with pytest.raises(NotFound, match="job 'job_z' not found"):
        st.job("job_z")
    with pytest.raises(NotFound, match="job 'job_b' not found"):
        st.job("job_b", "acme")
    assert st.job("job_b", "beta").tenant == "beta"


def test_an_update_is_written_and_returned(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    st.create_job(_job("job_a"))
    out = st.update_job("job_a", lambda r: setattr(r, "state", JobState.running))
    assert out.state is JobState.running and st.job("job_a").state is JobState.running
    with pytest.raises(NotFound):
        st.update_job("job_z", lambda r: None)
    assert not (tmp_path / "jobs" / "job_z" / "job.json").exists()


def test_a_refused_delete_keeps_the_job_and_an_allowed_one_takes_its_folder(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    st.create_job(_job("job_a"))
    (st.previews_dir("job_a")).mkdir()
    (st.previews_dir("job_a") / "cam.png").write_bytes(b"png")
    seen: list[str] = []

    def refuse(rec: JobRecord) -> None:
        seen.append(rec.id)
        raise PermissionError("running")

    with pytest.raises(PermissionError):
        st.delete_job("job_a", refuse)
    assert seen == ["job_a"] and st.job("job_a").id == "job_a"
    st.delete_job("job_a", lambda rec: None)
    assert not st.job_dir("job_a").exists()
    assert list(st.scan_jobs()) == []
    with pytest.raises(NotFound, match=r"^job 'job_a' not found$"):
        st.delete_job("job_a", lambda rec: None)


def test_a_vehicle_starts_empty_and_keeps_its_updates(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    fresh = st.vehicle("acme", "veh-1")
    assert fresh.vehicle_id == "veh-1" and fresh.tenant == "acme" and fresh.history == []
    assert not st.vehicle_path("acme", "veh-1").exists()
    out = st.update_vehicle("acme", "veh-1", lambda v: setattr(v, "tenant", "acme"))
    assert st.vehicle_path("acme", "veh-1").exists()
    assert st.vehicle("acme", "veh-1") == out
    assert st.vehicle("beta", "veh-1").tenant == "beta"  # another tenant's is its own
    with pytest.raises(NotFound, match="vehicle 'a/b' not found"):
        st.vehicle_path("acme", "a/b")


def test_a_tenant_is_made_once_and_updated_in_place(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    with pytest.raises(NotFound, match="tenant 'acme' not found"):
        st.tenant("acme")
    made: list[int] = []

    def make() -> TenantRecord:
        made.append(1)
        return TenantRecord(tenant="acme", webhook_secret="whsec_a")

    first = st.ensure_tenant("acme", make)
    again = st.ensure_tenant("acme", make)
    assert made == [1] and first == again == st.tenant("acme")
    out = st.update_tenant("acme", lambda t: setattr(t, "webhook_secret", "whsec_b"))
    assert out.webhook_secret == "whsec_b" == st.tenant("acme").webhook_secret
    with pytest.raises(NotFound):
        st.update_tenant("beta", lambda t: None)
    with pytest.raises(NotFound):
        st.tenant_path("../acme")


def test_an_atomic_write_leaves_no_temporary_file_even_when_it_fails(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "f.json"
    write_json_atomic(target, '{"a": 1}')
    assert target.read_text() == '{"a": 1}'
    write_bytes_atomic(target, b"two")
    assert target.read_bytes() == b"two"
    assert sorted(p.name for p in target.parent.iterdir()) == ["f.json"]

    with pytest.raises(TypeError):
        write_bytes_atomic(target, "not bytes")  # type: ignore[arg-type]
    assert target.read_bytes() == b"two"
    assert sorted(p.name for p in target.parent.iterdir()) == ["f.json"]


def test_a_lock_excludes_a_second_holder(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "rec.json"
    order: list[str] = []
    entered = threading.Event()

    def second() -> None:
        entered.wait()
        with locked(path):
            order.append("second")

    t = threading.Thread(target=second)
    t.start()
    with locked(path):
        entered.set()
        time.sleep(0.2)
        order.append("first")
    t.join()
    assert order == ["first", "second"]
    assert (tmp_path / "sub" / "rec.json.lock").exists()


def test_only_staging_older_than_the_limit_is_swept(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    edge = st.uploads_dir / "upload-edge"
    edge.mkdir()
    hour_ago = time.time() - 3600
    os.utime(edge, (hour_ago, hour_ago))
    assert st.sweep_uploads(2 * 3600) == []
    assert st.sweep_uploads(1800) == [edge]
    assert not edge.exists()


def test_what_is_not_found_is_named_in_words(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    cases = [
        (lambda: st.job("job_none"), "job 'job_none' not found"),
        (lambda: st.job("../x"), "job '../x' not found"),
        (lambda: st.drive_log_dir("a/b"), "drive log 'a/b' not found"),
        (lambda: st.tenant("nobody"), "tenant 'nobody' not found"),
        (lambda: st.tenant_path("a b"), "tenant 'a b' not found"),
        (lambda: st.update_tenant("nobody", lambda t: None), "tenant 'nobody' not found"),
        (lambda: st.vehicle_path("x/y", "veh-1"), "tenant 'x/y' not found"),
        (lambda: st.vehicle_path("acme", "a/b"), "vehicle 'a/b' not found"),
    ]
    for call, message in cases:
        with pytest.raises(NotFound) as info:
            call()
        assert str(info.value) == message


def test_a_vehicle_id_with_a_leading_dot_is_written_escaped(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    folder = tmp_path / "vehicles" / "acme"
    assert st.vehicle_path("acme", ".") == folder / "%2E.json"
    assert st.vehicle_path("acme", "..") == folder / "%2E..json"
    assert st.vehicle_path("acme", ".hidden") == folder / "%2Ehidden.json"
    assert st.vehicle_path("acme", "a.b") == folder / "a.b.json"


def test_a_job_record_that_cannot_be_read_is_not_scanned(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    st.create_job(_job("job_a"))
    (tmp_path / "jobs" / "job_dir" / "job.json").mkdir(parents=True)  # a folder, not a file
    (tmp_path / "jobs" / "job_bad").mkdir()
    (tmp_path / "jobs" / "job_bad" / "job.json").write_text("{not json")
    assert [j.id for j in st.scan_jobs()] == ["job_a"]


def test_an_atomic_write_makes_its_folders_and_stages_beside_its_target(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The temporary file sits in the target's folder, so the rename never crosses file
    systems (a data directory on its own disk), whatever TMPDIR says."""
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(elsewhere))
    staged: list[Path] = []
    real_replace = Path.replace

    def replace(self: Path, target: Path) -> Path:
        staged.append(self)
        return real_replace(self, target)

    monkeypatch.setattr(Path, "replace", replace)
    target = tmp_path / "data" / "a" / "b" / "x.json"
    write_json_atomic(target, '{"a": 1}')
    assert target.read_text() == '{"a": 1}'
    assert len(staged) == 1 and staged[0].parent == target.parent
    assert staged[0].name.startswith(".x.json.")
    assert list(elsewhere.iterdir()) == []


def test_storage_opens_an_existing_folder(tmp_path: Path) -> None:
    Storage(tmp_path).create_job(_job("job_a"))
    assert Storage(tmp_path).job("job_a").id == "job_a"


def test_records_are_written_indented_for_people_who_read_them(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    st.create_job(_job("job_a"))
    text = (tmp_path / "jobs" / "job_a" / "job.json").read_text()
    assert text == _job("job_a").model_validate_json(text).model_dump_json(indent=2)
    assert text.startswith('{\n  "')


def test_job_errors_name_the_job(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    st.create_job(_job("job_a"))
    with pytest.raises(FileExistsError, match=r"^job job_a exists$"):
        st.create_job(_job("job_a"))
    with pytest.raises(NotFound, match=r"^job 'job_b' not found$"):
        st.update_job("job_b", lambda rec: None)


def test_a_single_dot_is_no_id(tmp_path: Path) -> None:
    st = Storage(tmp_path)
    for bad in (".", ".."):
        with pytest.raises(NotFound):
            st.job_dir(bad)
