"""Abandoned jobs: found within seconds, retried from their checkpoint or failed clearly.

A worker killed without a word (SIGKILL, a lost machine) leaves its job in RQ's started
registry until the entry's TTL (the monitoring interval plus 60 s) runs out *and* some
worker's registry maintenance comes round, which can take ten minutes. The reaper, one loop
in every API process, looks every few seconds for started jobs whose worker has a stale
heartbeat or is gone, expires just those registry entries and lets RQ's own abandoned-job
handling run: a retry when retries are left (the next attempt resumes from the job's last
checkpoint), otherwise a failure. Failures are then written to the job record and announced.

It also reads the recent part of RQ's failed registry: a work horse that died while its
worker lived is failed there by the worker, but never written to the job's record.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from datetime import UTC, datetime

from redis import Redis
from rq.job import Job, JobStatus
from rq.registry import FailedJobRegistry, StartedJobRegistry
from rq.worker import Worker

from service import endings, retention
from service import queue as jobqueue
from service.records import JobRecord, JobState
from service.settings import ServiceSettings
from service.storage import NotFound, Storage

log = logging.getLogger("soac.reaper")
LOST = "worker lost: it stopped responding mid-job and no retries are left"
LOST_HORSE = "the work horse died (killed, out of memory or crashed) and no retries are left"
STAGING_MAX_AGE_S = 24 * 3600.0
"""A staging folder untouched this long belongs to an upload that will never finish (the
upload limit and proxies end any real one far sooner)."""
FAILED_WINDOW_S = 600.0
"""How far back RQ's failed registry is read on each pass: a failure is settled within
seconds, so a pass need not read a week of them."""


def stale_after_s(settings: ServiceSettings) -> float:
    """A working worker beats every ``min(30, worker_heartbeat_s)``; two missed beats and
    a margin for a busy Redis mean it is gone."""
    return 2 * min(30, settings.worker_heartbeat_s) + 5


def _alive(conn: Redis, name: str | None, stale_s: float, now: datetime) -> bool:
    if not name:
        return True  # not yet claimed by a worker: not ours to judge
    worker = Worker.find_by_key(Worker.redis_worker_namespace_prefix + name, connection=conn)
    if worker is None or worker.last_heartbeat is None:
        return False
    beat = worker.last_heartbeat
    if beat.tzinfo is None:
        beat = beat.replace(tzinfo=UTC)
    return (now - beat).total_seconds() <= stale_s


def reap(conn: Redis, storage: Storage, settings: ServiceSettings) -> list[str]:
    """Hand the jobs of dead workers to RQ's abandoned-job handling; their ids."""
    q = jobqueue.queue(conn, settings.queue_name)
    registry = StartedJobRegistry(queue=q)
    now = datetime.now(UTC)
    stale_s = stale_after_s(settings)
    dead: dict[str, str] = {}
    for entry in conn.zrange(registry.key, 0, -1):
        entry_s = entry.decode() if isinstance(entry, bytes) else str(entry)
        job_id = registry.parse_job_id(entry_s)
        try:
            job = Job.fetch(job_id, connection=conn, serializer=q.serializer)
        except Exception:
            continue
        if not _alive(conn, job.worker_name, stale_s, now):
            dead[entry_s] = job_id
    if not dead:
        return []
    # Expire exactly these entries; RQ's cleanup then retries or fails them (and only them:
    # every live entry's score is in the future).
    conn.zadd(registry.key, dict.fromkeys(dead, 0), xx=True)
    registry.cleanup(timestamp=1)
    for job_id in dead.values():
        log.warning("job %s: its worker is gone; handed to retry or failure", job_id)
        _settle(conn, storage, job_id)
    return list(dead.values())


def _settle(conn: Redis, storage: Storage, job_id: str) -> None:
    job = jobqueue.fetch(conn, job_id)
    if job is None or jobqueue.rq_status(job, refresh=True) == JobStatus.FAILED:
        endings.fail_lost(conn, storage, job_id, LOST)
        return
    changed = False

    def requeue(r: JobRecord) -> None:
        nonlocal changed
        if not r.state.terminal:
            r.state = JobState.queued
            r.error = "worker lost; retrying from the last checkpoint"
            changed = True

    try:
        rec = storage.update_job(job_id, requeue)
    except NotFound:
        return
    if changed:
        endings.announce(conn, storage, rec)


def settle_failed(conn: Redis, storage: Storage, settings: ServiceSettings) -> list[str]:
    """Record the recent failures RQ knows of and the job records do not: a work horse that
    died (out of memory, a segfault, a CUDA abort, the hard timeout) with no retries left,
    whose worker lived on to move the job to RQ's failed registry. Their ids."""
    q = jobqueue.queue(conn, settings.queue_name)
    registry = FailedJobRegistry(queue=q)
    # A failed entry's score is its expiry, the failure's time plus the failure TTL.
    since = time.time() + jobqueue.FAILURE_TTL_S - FAILED_WINDOW_S
    settled = []
    for entry in conn.zrangebyscore(registry.key, since, "+inf"):
        job_id = registry.parse_job_id(entry.decode() if isinstance(entry, bytes) else entry)
        try:
            if storage.job(job_id).state.terminal:
                continue
        except (NotFound, ValueError):
            continue
        detail = endings.rq_failure(jobqueue.fetch(conn, job_id))
        reason = f"{LOST_HORSE} ({detail})" if detail else LOST_HORSE
        if endings.fail_lost(conn, storage, job_id, reason) is not None:
            log.warning("job %s: failed outside its worker's reach (%s)", job_id, reason)
            settled.append(job_id)
    return settled


class Reaper:
    def __init__(self, settings: ServiceSettings, conn: Redis, storage: Storage) -> None:
        self.settings = settings
        self.conn = conn
        self.storage = storage

    def housekeeping(self) -> None:
        """Staging left by dead uploads, then the retention of ended jobs."""
        self.storage.sweep_uploads(STAGING_MAX_AGE_S)
        gone = retention.expire(
            self.storage,
            datetime.now(UTC),
            self.settings.checkpoint_retention_s,
            self.settings.job_retention_s,
        )
        if gone.jobs or gone.checkpoints:
            log.info(
                "retention: %d job(s) deleted, checkpoints of %d removed",
                len(gone.jobs),
                len(gone.checkpoints),
            )

    async def run(self, stop: asyncio.Event) -> None:
        poll_s = self.settings.reaper_interval_s
        swept_at = -float("inf")
        while not stop.is_set():
            if time.monotonic() - swept_at >= self.settings.housekeeping_interval_s:
                swept_at = time.monotonic()
                try:
                    await asyncio.to_thread(self.housekeeping)
                except OSError:
                    log.exception("housekeeping")
            try:
                await asyncio.to_thread(reap, self.conn, self.storage, self.settings)
                await asyncio.to_thread(settle_failed, self.conn, self.storage, self.settings)
            except Exception:  # a Redis restart must not end the loop
                log.exception("reaper")
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), timeout=poll_s)
