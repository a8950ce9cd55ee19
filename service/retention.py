"""Retention: what storage keeps of a job once it has ended.

A job's checkpoints serve only its own retries, which end with it; they are the bulk of its
folder and go first. Its record, result, previews and losses go later, where a retention is
set. A job whose result a vehicle accepted is kept (its id is in the vehicle's history), and
so is one with a webhook still being delivered (the deliverer reports into its record).
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from datetime import datetime

from service.records import JobRecord
from service.storage import NotFound, Storage


@dataclass
class Expired:
    """What one pass removed: job ids whose checkpoints went, and jobs deleted whole."""

    checkpoints: list[str] = field(default_factory=list)
    jobs: list[str] = field(default_factory=list)


class _Kept(Exception):
    """The job changed under its lock: it is no longer one to delete."""


def _deletable(rec: JobRecord, now: datetime, after_s: float) -> bool:
    if not rec.state.terminal or rec.finished_at is None or rec.accepted_at is not None:
        return False
    if any(not (w.delivered or w.gave_up) for w in rec.webhooks):
        return False
    return (now - rec.finished_at).total_seconds() >= after_s


def expire(
    storage: Storage, now: datetime, checkpoints_after_s: float | None, jobs_after_s: float | None
) -> Expired:
    """Delete the checkpoints of jobs ended ``checkpoints_after_s`` ago and, where
    ``jobs_after_s`` is set, every ended job older than that which is neither accepted nor
    still delivering a webhook. ``None`` keeps that part for ever."""
    out = Expired()
    for rec in storage.scan_jobs():
        if jobs_after_s is not None and _deletable(rec, now, jobs_after_s):

            def check(current: JobRecord) -> None:
                if not _deletable(current, now, jobs_after_s):
                    raise _Kept

            try:
                storage.delete_job(rec.id, check)
            except (_Kept, NotFound):
                continue
            out.jobs.append(rec.id)
            continue
        if checkpoints_after_s is None or not rec.state.terminal or rec.finished_at is None:
            continue
        folder = storage.checkpoint_dir(rec.id)
        if folder.is_dir() and (now - rec.finished_at).total_seconds() >= checkpoints_after_s:
            shutil.rmtree(folder, ignore_errors=True)
            out.checkpoints.append(rec.id)
    return out
