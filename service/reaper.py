"""Abandoned jobs: found within seconds, retried from their checkpoint or failed clearly.

A worker killed without a word (SIGKILL, a lost machine) leaves its job in RQ's started
registry until the entry's TTL (the monitoring interval plus 60 s) runs out *and* some
worker's registry maintenance comes round, which can take ten minutes. The reaper, one loop
in every API process, looks every few seconds for started jobs whose worker has a stale
heartbeat or is gone, expires just those registry entries and lets RQ's own abandoned-job
handling run: a retry when retries are left (the next attempt resumes from the job's last
checkpoint), otherwise a failure. Failures are then written to the job record and announced.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from datetime import UTC, datetime

from redis import Redis
from rq.job import Job, JobStatus
from rq.registry import StartedJobRegistry
from rq.worker import Worker

from service import queue as jobqueue
from service import webhooks
from service.records import JobRecord, JobState, utcnow
from service.settings import ServiceSettings
from service.storage import NotFound, Storage

log = logging.getLogger("soac.reaper")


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
    failed = job is None or jobqueue.rq_status(job, refresh=True) == JobStatus.FAILED
    message = "worker lost: it stopped responding mid-job and no retries are left"
    ended = changed = False

    def change(r: JobRecord) -> None:
        nonlocal ended, changed
        if r.state.terminal:
            return
        changed = True
        if failed:
            r.state = JobState.failed
            r.error = message
            r.finished_at = utcnow()
            ended = True
        else:
            r.state = JobState.queued
            r.error = "worker lost; retrying from the last checkpoint"

    try:
        rec = storage.update_job(job_id, change)
    except NotFound:
        return
    if not changed:
        return
    jobqueue.publish(
        conn,
        job_id,
        "state",
        {"state": rec.state.value, "error": rec.error, "attempt": rec.attempts},
    )
    # Only the reaper that ended the job announces it: several API processes may reap at once.
    if ended:
        webhooks.schedule(conn, storage, rec, "job.failed")


class Reaper:
    def __init__(self, settings: ServiceSettings, conn: Redis, storage: Storage) -> None:
        self.settings = settings
        self.conn = conn
        self.storage = storage

    async def run(self, stop: asyncio.Event) -> None:
        poll_s = self.settings.reaper_interval_s
        while not stop.is_set():
            try:
                await asyncio.to_thread(reap, self.conn, self.storage, self.settings)
            except Exception:  # a Redis restart must not end the loop
                log.exception("reaper")
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), timeout=poll_s)
