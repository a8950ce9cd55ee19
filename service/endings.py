"""A job's ending, recorded and announced once, whoever notices it first.

An ending that the worker could not write (a work horse killed by the kernel, a segfault, the
hard timeout, a lost machine) is noticed by the reaper, by a reader of the job, or by its event
stream. Each of them calls :func:`fail_lost`; the one whose record update changes the state
publishes the state event, and the webhook's id is fixed per job and event, so however many
notice it, the ending is published and webhooked once.
"""

from __future__ import annotations

from redis import Redis
from rq.job import Job

from service import metrics, tenant_limits, webhooks
from service import queue as jobqueue
from service.records import JobRecord, JobState, utcnow
from service.storage import NotFound, Storage


def rq_failure(job: Job | None) -> str | None:
    """The last line of the exception RQ recorded for a failed job, if any (for a horse that
    died: ``Work-horse terminated unexpectedly; waitpid returned 9 (signal 9)``)."""
    latest = job.latest_result() if job is not None else None
    text = (latest.exc_string or "").strip() if latest is not None else ""
    return text.splitlines()[-1] if text else None


def fail_lost(conn: Redis, storage: Storage, job_id: str, reason: str) -> JobRecord | None:
    """Fail a job that is not already ended; ``None`` if it has no record."""
    changed = False

    def fail(r: JobRecord) -> None:
        nonlocal changed
        if r.state.terminal:
            return
        r.state = JobState.failed
        r.error = reason
        r.finished_at = utcnow()
        changed = True

    try:
        rec = storage.update_job(job_id, fail)
    except NotFound:
        return None
    if changed:
        announce(conn, storage, rec)
    return rec


def announce(conn: Redis, storage: Storage, rec: JobRecord) -> None:
    """The state event of ``rec``'s current state and, for an ending, its webhook."""
    jobqueue.publish(
        conn,
        rec.id,
        "state",
        {"state": rec.state.value, "error": rec.error, "attempt": rec.attempts},
    )
    if rec.state.terminal:
        tenant_limits.job_ended(conn, rec.tenant, rec.id)
        metrics.count_ending(conn, rec)
        webhooks.schedule(conn, storage, rec, f"job.{rec.state.value}")
