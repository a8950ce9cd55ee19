"""The record index: lists by state, vehicle and log kept by storage's writes, entries left
by a crash skipped and repaired, and a rebuild from the files when Redis lost the index."""

from __future__ import annotations

import threading
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

from redis import Redis

from service.record_index import RecordIndex
from service.records import DriveLogRecord, DriveLogState, JobRecord, JobState
from service.storage import Storage, locked
from tests.service.conftest import indexed, job_record

T0 = datetime(2026, 12, 23, tzinfo=UTC)


def _job(job_id: str, minutes: int, vehicle: str | None = "veh-1", log: str = "log_1") -> JobRecord:
    return job_record(job_id, "acme", T0 + timedelta(minutes=minutes), vehicle, log)


def _ids(st: Storage, **filters: object) -> list[str]:
    return st.index.ids(st.index.jobs_key("acme", **filters))  # type: ignore[arg-type]


def _set_state(st: Storage, job_id: str, state: JobState) -> None:
    st.update_job(job_id, lambda r: setattr(r, "state", state))


def test_lists_follow_every_write(tmp_path: Path, redis: Redis) -> None:
    st = indexed(tmp_path, redis)
    st.create_job(_job("j1", 1))
    st.create_job(_job("j2", 2, vehicle="veh-2"))
    st.create_job(_job("j3", 3, log="log_2"))
    st.create_job(_job("j4", 4, vehicle=None))
    _set_state(st, "j1", JobState.running)
    _set_state(st, "j3", JobState.running)
    _set_state(st, "j3", JobState.succeeded)
    assert _ids(st) == ["j4", "j3", "j2", "j1"]
    assert _ids(st, state=JobState.queued) == ["j4", "j2"]
    assert _ids(st, state=JobState.running) == ["j1"]
    assert _ids(st, state=JobState.succeeded) == ["j3"]
    assert _ids(st, vehicle_id="veh-1") == ["j3", "j1"]
    assert _ids(st, drive_log_id="log_1") == ["j4", "j2", "j1"]
    assert _ids(st, state=JobState.running, vehicle_id="veh-1", drive_log_id="log_1") == ["j1"]
    assert st.index.count(st.index.jobs_key("acme", JobState.queued, "veh-2")) == 1
    st.delete_job("j1", lambda r: None)
    assert _ids(st) == ["j4", "j3", "j2"] and _ids(st, state=JobState.running) == []
    assert _ids(st, vehicle_id="veh-1") == ["j3"]
    # Intersections leave no temporary keys behind.
    assert not list(redis.scan_iter(f"{st.index.prefix}:tmp:*"))


def test_an_entry_a_crash_left_is_skipped_then_repaired(tmp_path: Path, redis: Redis) -> None:
    st = indexed(tmp_path, redis)
    st.create_job(_job("j1", 1))
    st.create_job(_job("j2", 2))
    # A writer that died between writing j1 as running and dropping its queued entry, and
    # one that died between deleting j2's record and its entries.
    st.update_job("j1", lambda r: setattr(r, "state", JobState.running))
    queued = st.index.jobs_key("acme", JobState.queued)
    redis.zadd(queued[0], {"j1": 1})
    (st.job_dir("j2") / "job.json").unlink()
    assert _ids(st, state=JobState.queued) == ["j2", "j1"]
    st.repair_job_index("j1", queued)
    st.repair_job_index("j2", st.index.jobs_key("acme"))
    st.repair_job_index("j2", queued)
    assert _ids(st, state=JobState.queued) == [] and _ids(st) == ["j1"]
    # A repair asked of the key of the state the job is in, and of its vehicle's, keeps both.
    st.repair_job_index("j1", st.index.jobs_key("acme", JobState.running, "veh-1"))
    assert _ids(st, state=JobState.running) == ["j1"] and "j1" in _ids(st, vehicle_id="veh-1")


def test_a_log_entry_without_its_record_is_dropped(tmp_path: Path, redis: Redis) -> None:
    st = indexed(tmp_path, redis)

    def log(log_id: str, minutes: int) -> DriveLogRecord:
        created = T0 + timedelta(minutes=minutes)
        return DriveLogRecord(
            id=log_id, tenant="acme", state=DriveLogState.validating, size_bytes=10,
            created_at=created,
        )  # fmt: skip

    for i in (1, 2):
        staging = tmp_path / f"upload-{i}"
        staging.mkdir()
        st.create_drive_log(log(f"l{i}", i), staging)
    (st.drive_log_dir("l1") / "record.json").unlink()  # its folder is still there
    st.index.log_added(log("l3", 3))  # an entry whose log never got a folder
    keys = st.index.logs_key("acme")
    assert st.index.ids(keys) == ["l3", "l2", "l1"]
    for log_id in ("l1", "l2", "l3"):
        st.repair_log_index(log_id, keys)
    assert st.index.ids(keys) == ["l2"]
    assert st.has_job("j1") is False


def test_a_repair_waits_for_a_record_being_written(tmp_path: Path, redis: Redis) -> None:
    st = indexed(tmp_path, redis)
    rec = _job("j1", 1)
    path = st.job_dir("j1") / "job.json"
    entered = threading.Event()
    repaired = threading.Event()

    def repair() -> None:
        entered.wait()
        st.repair_job_index("j1", st.index.jobs_key("acme"))
        repaired.set()

    helper = threading.Thread(target=repair)
    helper.start()
    with locked(path):  # as create_job holds it: the entry first, the record next
        st.index.job_added(rec)
        entered.set()
        time.sleep(0.3)
        assert not repaired.is_set()  # the repair waits on the record's lock
        path.write_text(rec.model_dump_json())
    helper.join(10)
    assert repaired.is_set() and _ids(st) == ["j1"] and st.has_job("j1")


def test_a_lost_index_is_rebuilt_from_the_files(tmp_path: Path, redis: Redis) -> None:
    unlisted = Storage(tmp_path)  # as the key commands open it: records written unlisted
    for i in range(3):
        unlisted.create_job(_job(f"j{i}", i))
    unlisted.update_job("j1", lambda r: setattr(r, "state", JobState.failed))
    st = Storage(tmp_path, redis)
    redis.delete(f"{st.index.prefix}:built")  # as after Redis lost its data
    assert _ids(st) == ["j2", "j1", "j0"]
    assert _ids(st, state=JobState.failed) == ["j1"]
    # Another process on the same directory shares the index; another directory does not.
    assert Storage(tmp_path, redis).storage_id == st.storage_id
    other = Storage(tmp_path / "other", redis)
    assert other.storage_id != st.storage_id and _ids(other) == []


def test_a_rebuild_is_done_by_one_reader_while_the_others_wait(
    tmp_path: Path, redis: Redis
) -> None:
    st = indexed(tmp_path, redis)
    st.create_job(_job("j1", 1))
    index = RecordIndex(redis, st.index.prefix)
    redis.delete(f"{index.prefix}:built")
    rebuilt: list[int] = []
    original = index.rebuild

    def counted(*args: object) -> None:
        rebuilt.append(1)
        time.sleep(0.2)
        original(*args)  # type: ignore[arg-type]

    index.rebuild = counted  # type: ignore[method-assign]
    readers = [threading.Thread(target=index.ensure_built, args=(st,)) for _ in range(4)]
    for t in readers:
        t.start()
    for t in readers:
        t.join(10)
    assert rebuilt == [1] and index.ids(index.jobs_key("acme")) == ["j1"]
