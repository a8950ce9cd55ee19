"""The one RQ task: calibrate the drive log of a job whose id is the whole payload.

Runs in a work horse that ``SpawnWorker`` starts per job, so ``CUDA_VISIBLE_DEVICES`` of
the worker holds and no CUDA state is inherited by a fork. The job record in storage is the
truth about a job; RQ's meta carries live progress (written here only).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
from typing import Any

from redis import Redis, RedisError
from rq import get_current_job
from rq.job import Job

from service import endings
from service import queue as jobqueue
from service.fleet import drift, result_poses, starting_priors
from service.records import JobRecord, JobState, Progress, VehicleRecord, utcnow
from service.settings import ServiceSettings
from service.storage import Storage, write_bytes_atomic, write_json_atomic
from soac.calib.progress import CalibrationStopped, ProgressEvent
from soac.evaluate import calibration_errors
from soac.log import read_log
from soac.pipeline import calibrate
from worker.lifeline import die_with_parent
from worker.loss_history import LossHistory
from worker.previews import write_previews

log = logging.getLogger("soac.worker")
META_EVERY_S = 0.5
LOSSES_EVERY_S = 5.0
STOP_POLL_S = 0.25


class _Skip(Exception):
    """The job ended (cancelled) before this attempt began."""


class _Reporter:
    """Progress to RQ meta and the event stream, losses to the job's history in storage;
    the stop flag polled from Redis."""

    def __init__(self, conn: Redis, job: Job | None, job_id: str, storage: Storage) -> None:
        self.conn = conn
        self.job = job
        self.job_id = job_id
        self.storage = storage
        self.last: dict[str, Any] | None = None
        path = storage.losses_path(job_id)
        try:
            self.losses = LossHistory.from_json(path.read_text())
        except (OSError, ValueError):
            self.losses = LossHistory()
        self._losses_at = time.monotonic()
        self._meta_at = 0.0
        self._stop_at = 0.0
        self._stop = False

    def progress(self, event: ProgressEvent) -> None:
        data = event.as_dict()
        self.last = data
        now = time.monotonic()
        self.losses.add(data)
        if now - self._losses_at >= LOSSES_EVERY_S:
            self.save_losses()
        # Progress is best-effort: a Redis restart must not cost an hour of calibration.
        try:
            jobqueue.publish(self.conn, self.job_id, "progress", data)
            if self.job is not None and (
                now - self._meta_at >= META_EVERY_S or event.phase != "train"
            ):
                self.job.meta["progress"] = data
                self.job.save_meta()
                self._meta_at = now
        except RedisError:
            log.warning("job %s: progress not published (Redis unavailable)", self.job_id)

    def save_losses(self) -> None:
        # Best-effort, as progress is: a full disk must not cost the calibration or its ending.
        self._losses_at = time.monotonic()
        try:
            path = self.storage.losses_path(self.job_id)
            write_bytes_atomic(path, self.losses.to_json().encode())
        except OSError:
            log.warning("job %s: loss history not written", self.job_id, exc_info=True)

    def should_stop(self) -> bool:
        now = time.monotonic()
        if not self._stop and now - self._stop_at >= STOP_POLL_S:
            try:
                self._stop = jobqueue.cancel_requested(self.conn, self.job_id)
            except RedisError:
                log.warning("job %s: cancel flag unreadable (Redis unavailable)", self.job_id)
            self._stop_at = now
        return self._stop


class _Superseded(Exception):
    """A newer attempt of the job has begun (or the job ended): this one must not finish it."""


def run_calibration(job_id: str) -> dict[str, Any]:
    die_with_parent()
    settings = ServiceSettings()
    conn = jobqueue.connect(settings.redis_url_or_fail())
    storage = Storage(settings.data_dir, conn)
    job = get_current_job()

    def begin(rec: JobRecord) -> None:
        if rec.state.terminal:
            raise _Skip
        if jobqueue.cancel_requested(conn, job_id) or rec.cancel_requested:
            rec.state = JobState.cancelled
            rec.finished_at = utcnow()
            return
        rec.state = JobState.running
        rec.started_at = rec.started_at or utcnow()
        rec.attempts += 1
        rec.worker = os.environ.get("RQ_WORKER_ID")
        rec.error = None

    try:
        rec = storage.update_job(job_id, begin)
    except _Skip:
        return {"state": "skipped"}
    attempt = rec.attempts

    def still_mine(r: JobRecord) -> None:
        if r.state.terminal or r.attempts != attempt:
            raise _Superseded

    endings.announce(conn, storage, rec)
    if rec.state is JobState.cancelled:
        return {"state": rec.state.value}

    reporter = _Reporter(conn, job, job_id, storage)
    try:
        # The calibration drops what its own time-offset reach leaves uncovered.
        drive_log = read_log(storage.drive_log_root(rec.drive_log_id), time_bound_s=0.0)
        vehicle: VehicleRecord | None = (
            storage.vehicle(rec.tenant, rec.vehicle_id) if rec.vehicle_id else None
        )
        priors, source = starting_priors(drive_log, rec.request.priors, vehicle)
        storage.update_job(job_id, lambda r: setattr(r, "prior_source", source))
        result = calibrate(
            drive_log,
            rec.request.calib_config(),
            priors=priors,
            progress=reporter.progress,
            should_stop=reporter.should_stop,
            checkpoint_dir=storage.checkpoint_dir(job_id),
            resume=True,
        )
    except CalibrationStopped:
        rec = storage.update_job(job_id, lambda r: _end(r, JobState.cancelled, reporter, None))
        endings.announce(conn, storage, rec)
        return {"state": rec.state.value}
    except BaseException as exc:
        retrying = bool(job is not None and job.should_retry)
        state = JobState.queued if retrying else JobState.failed
        message = _public_error(exc, storage, rec.drive_log_id)

        def end(r: JobRecord) -> None:
            still_mine(r)
            _end(r, state, reporter, message)

        try:
            rec = storage.update_job(job_id, end)
        except _Superseded:
            raise exc from None
        endings.announce(conn, storage, rec)
        raise

    try:
        still_mine(storage.job(job_id))
    except _Superseded:
        log.warning("job %s: attempt %d superseded; its result is dropped", job_id, attempt)
        return {"state": "superseded"}
    current = vehicle.current if vehicle is not None else None
    # The result's model allows extra fields; these are the service's additions to the spec.
    result.job_id = job_id
    result.prior_source = source
    result.drift_from_current = drift(result, current)
    truth = drive_log.ground_truth()
    if truth is not None:
        result.ground_truth_error = {
            label: {
                sid: dataclasses.asdict(e)
                for sid, e in calibration_errors(calib, truth, drive_log.reference).items()
            }
            for label, calib in (("prior", priors), ("result", result_poses(result)))
        }
    write_json_atomic(storage.result_path(job_id), result.model_dump_json(indent=2))
    previews = write_previews(
        storage, job_id, drive_log, priors, result_poses(result), settings.preview_frames
    )

    extra = result.model_extra or {}

    def succeed(r: JobRecord) -> None:
        still_mine(r)
        _end(r, JobState.succeeded, reporter, None)
        r.previews = list(previews)
        r.preview_frames = previews
        r.verdict = extra.get("verdict")
        r.sensor_verdicts = {
            sid: s.quality["verdict"] for sid, s in result.sensors.items() if "verdict" in s.quality
        }

    try:
        rec = storage.update_job(job_id, succeed)
    except _Superseded:
        return {"state": "superseded"}
    endings.announce(conn, storage, rec)
    return {"state": rec.state.value}


def _public_error(exc: BaseException, storage: Storage, log_id: str) -> str:
    """The error as the tenant reads it: the service's own paths named for what they are, so
    no message shows where or how the storage is laid out."""
    text = f"{type(exc).__name__}: {exc}"
    text = text.replace(str(storage.drive_log_root(log_id)), f"drive log {log_id}")
    return text.replace(str(storage.root.resolve()), "<storage>").replace(
        str(storage.root), "<storage>"
    )


def _end(rec: JobRecord, state: JobState, reporter: _Reporter, error: str | None) -> None:
    reporter.save_losses()
    rec.state = state
    rec.error = error
    if reporter.last is not None:
        rec.progress = Progress.model_validate(reporter.last)
    if state.terminal:
        rec.finished_at = utcnow()
