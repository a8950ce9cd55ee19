"""Retention of ended jobs, on a real storage folder, and the reaper applying it."""

from __future__ import annotations

import asyncio
from datetime import UTC, datetime, timedelta
from pathlib import Path

from redis import Redis

from service.reaper import Reaper
from service.records import JobRecord, JobRequestRecord, JobState, WebhookStatus
from service.retention import expire
from service.settings import ServiceSettings
from service.storage import Storage

NOW = datetime(2026, 12, 23, 12, 0, tzinfo=UTC)
HOUR = 3600.0


def _job(storage: Storage, job_id: str, state: JobState, ended_h: float | None, **fields) -> None:
    rec = JobRecord(
        id=job_id,
        tenant="acme",
        drive_log_id="log_0000000000000001",
        vehicle_id=None,
        request=JobRequestRecord(drive_log_id="log_0000000000000001"),
        state=state,
        finished_at=None if ended_h is None else NOW - timedelta(hours=ended_h),
        **fields,
    )
    storage.create_job(rec)
    ckpt = storage.checkpoint_dir(job_id)
    ckpt.mkdir(parents=True)
    (ckpt / "epoch_0001.pt").write_bytes(b"x" * 100)
    storage.result_path(job_id).write_text("{}")


def test_checkpoints_go_first_and_jobs_only_where_a_retention_is_set(tmp_path: Path) -> None:
    storage = Storage(tmp_path)
    _job(storage, "job_old", JobState.succeeded, ended_h=30)
    _job(storage, "job_recent", JobState.failed, ended_h=2)
    _job(storage, "job_running", JobState.running, ended_h=None)
    gone = expire(storage, NOW, checkpoints_after_s=24 * HOUR, jobs_after_s=None)
    assert gone.checkpoints == ["job_old"] and gone.jobs == []
    assert not storage.checkpoint_dir("job_old").exists()
    assert storage.result_path("job_old").is_file()  # only the checkpoints went
    assert storage.checkpoint_dir("job_recent").is_dir()
    assert storage.checkpoint_dir("job_running").is_dir()
    # A second pass finds nothing more to do.
    assert expire(storage, NOW, 24 * HOUR, None).checkpoints == []


def test_old_ended_jobs_are_deleted_unless_accepted_or_still_delivering(tmp_path: Path) -> None:
    storage = Storage(tmp_path)
    pending = WebhookStatus(delivery_id="d1", event="job.succeeded", url="https://x.example/")
    done = pending.model_copy(update={"delivery_id": "d2", "delivered": True})
    _job(storage, "job_plain", JobState.cancelled, ended_h=50)
    _job(storage, "job_accepted", JobState.succeeded, ended_h=50, accepted_at=NOW)
    _job(storage, "job_delivering", JobState.succeeded, ended_h=50, webhooks=[done, pending])
    _job(storage, "job_delivered", JobState.failed, ended_h=50, webhooks=[done])
    _job(storage, "job_young", JobState.succeeded, ended_h=10)
    _job(storage, "job_queued", JobState.queued, ended_h=None)
    gone = expire(storage, NOW, checkpoints_after_s=None, jobs_after_s=48 * HOUR)
    assert sorted(gone.jobs) == ["job_delivered", "job_plain"]
    assert gone.checkpoints == []  # None keeps every checkpoint
    left = sorted(r.id for r in storage.scan_jobs())
    assert left == ["job_accepted", "job_delivering", "job_queued", "job_young"]
    assert not storage.job_dir("job_plain").exists()
    assert storage.checkpoint_dir("job_accepted").is_dir()


def test_the_reaper_applies_the_retention_on_its_own(tmp_path: Path, redis_url: str) -> None:
    settings = ServiceSettings(
        redis_url=redis_url,
        data_dir=tmp_path,
        housekeeping_interval_s=0.2,
        reaper_interval_s=0.1,
        checkpoint_retention_s=HOUR,
        job_retention_s=100 * HOUR,
    )
    storage = Storage(tmp_path)
    now = datetime.now(UTC)
    for job_id, hours in (("job_two_hours", 2.0), ("job_week", 200.0), ("job_now", 0.0)):
        _job(storage, job_id, JobState.succeeded, ended_h=0)
        storage.update_job(
            job_id, lambda r, h=hours: setattr(r, "finished_at", now - timedelta(hours=h))
        )

    async def run_a_while() -> None:
        stop = asyncio.Event()
        conn = Redis.from_url(redis_url)
        task = asyncio.create_task(Reaper(settings, conn, storage).run(stop))
        await asyncio.sleep(1.0)
        stop.set()
        await task
        conn.close()

    asyncio.run(run_a_while())
    assert sorted(r.id for r in storage.scan_jobs()) == ["job_now", "job_two_hours"]
    assert not storage.checkpoint_dir("job_two_hours").exists()
    assert storage.checkpoint_dir("job_now").is_dir()
