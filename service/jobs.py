"""Job lifecycle on the API side: create (idempotent), present, cancel, accept."""

from __future__ import annotations

import hashlib
import json
import secrets
import time
from dataclasses import dataclass

from fastapi.concurrency import run_in_threadpool
from redis import Redis
from redis import asyncio as aredis
from rq.job import JobStatus

from service import endings, fleet, tenant_limits, webhooks
from service import queue as jobqueue
from service.config_bounds import ConfigBoundError, check_overrides
from service.records import (
    DriveLogRecord,
    DriveLogState,
    JobRecord,
    JobRequestRecord,
    JobState,
    Progress,
    utcnow,
)
from service.schemas import JobCreate, JobOut
from service.settings import ServiceSettings
from service.storage import NotFound, Storage
from service.webhook_targets import TargetRefused, check_scheme_and_literal
from soac.calib.config import ConfigError
from soac.log.schema import CalibrationResult, Manifest


class JobRequestError(ValueError):
    """A job request that cannot run; ``field`` names the offending part of the body."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field


class Conflict(Exception):
    """The job is not in a state that allows the action (409)."""


class LogNotReady(Exception):
    """The job's drive log is still being validated, or was refused (409); ``log`` is its
    record."""

    def __init__(self, log: DriveLogRecord) -> None:
        what = (
            "is still being validated; start the job once it is ready"
            if log.state is DriveLogState.validating
            else "is invalid: no job can use it"
        )
        super().__init__(f"drive log {log.id} {what}")
        self.log = log


@dataclass
class Jobs:
    settings: ServiceSettings
    storage: Storage
    conn: Redis

    @property
    def _queue(self) -> str:
        return self.settings.queue_name

    # -- create --------------------------------------------------------------------------
    def _normalise(self, tenant: str, body: JobCreate) -> tuple[JobRequestRecord, DriveLogRecord]:
        try:
            log_rec = self.storage.drive_log(body.drive_log_id, tenant)
        except NotFound as exc:
            raise JobRequestError("drive_log_id", str(exc)) from exc
        if log_rec.state is not DriveLogState.ready:
            raise LogNotReady(log_rec)
        if body.priors:
            manifest_path = self.storage.drive_log_root(log_rec.id) / "manifest.json"
            manifest = Manifest.model_validate_json(manifest_path.read_text())
            known = {s.id for s in manifest.sensors}
            unknown = sorted(set(body.priors) - known)
            if unknown:
                raise JobRequestError(f"priors.{unknown[0]}", "no such sensor in the drive log")
        if body.callback_url is not None and not webhooks.host_allowed(
            str(body.callback_url), self.settings.webhook_allowed_hosts
        ):
            allowed = ", ".join(self.settings.webhook_allowed_hosts) or "none"
            raise JobRequestError(
                "callback_url",
                f"host {body.callback_url.host!r} is not on the webhook allow-list ({allowed}; "
                "SOAC_WEBHOOK_ALLOWED_HOSTS)",
            )
        if body.callback_url is not None:
            try:
                check_scheme_and_literal(str(body.callback_url), self.settings)
            except TargetRefused as exc:
                raise JobRequestError("callback_url", str(exc)) from exc
        request = JobRequestRecord(
            drive_log_id=body.drive_log_id,
            method=body.method,
            preset=body.preset,
            config=body.config,
            priors=body.priors,
            callback_url=str(body.callback_url) if body.callback_url else None,
        )
        try:
            config = request.calib_config()
        except ConfigError as exc:
            raise JobRequestError("config", str(exc)) from exc
        try:
            check_overrides(body.config, config, self.settings.max_job_steps)
        except ConfigBoundError as exc:
            raise JobRequestError(exc.field, str(exc).split(": ", 1)[1]) from exc
        return request, log_rec

    def create(
        self, tenant: str, body: JobCreate, idempotency_key: str | None
    ) -> tuple[JobRecord, bool]:
        """The new (or, for a repeated ``Idempotency-Key``, the earlier) job; ``True`` when
        this call created it."""
        request, log_rec = self._normalise(tenant, body)
        job_id = "job_" + secrets.token_hex(8)
        if idempotency_key is not None:
            digest = hashlib.sha256(request.model_dump_json().encode()).hexdigest()
            key = f"soac:idem:{tenant}:{hashlib.sha256(idempotency_key.encode()).hexdigest()}"
            claim = json.dumps({"digest": digest, "job_id": job_id})
            if not self.conn.set(key, claim, nx=True, ex=self.settings.idempotency_ttl_s):
                earlier = json.loads(self.conn.get(key) or b"{}")
                if earlier.get("digest") != digest:
                    raise JobRequestError(
                        "Idempotency-Key", "was used before with a different request body"
                    )
                return self._wait_for_record(earlier["job_id"], tenant), False
        try:
            record = self._start(tenant, job_id, request, log_rec)
        except BaseException:
            if idempotency_key is not None:
                self.conn.delete(key)
            raise
        return record, True

    def _start(
        self, tenant: str, job_id: str, request: JobRequestRecord, log_rec: DriveLogRecord
    ) -> JobRecord:
        record = JobRecord(
            id=job_id,
            tenant=tenant,
            drive_log_id=request.drive_log_id,
            vehicle_id=log_rec.vehicle_id,
            request=request,
        )
        tenant_limits.admit_job(
            self.conn, self.storage, tenant, job_id, self.settings.max_active_jobs_per_tenant
        )
        try:
            self.storage.create_job(record)
        except BaseException:
            tenant_limits.job_ended(self.conn, tenant, job_id)
            raise
        jobqueue.publish(self.conn, job_id, "state", {"state": "queued", "attempt": 0})
        jobqueue.enqueue(
            self.conn,
            self.settings.queue_name,
            job_id,
            timeout_s=self.settings.job_timeout_s,
            retries=self.settings.job_retries,
            retry_delays_s=self.settings.job_retry_delays_s,
        )
        return record

    def _wait_for_record(self, job_id: str, tenant: str) -> JobRecord:
        # A concurrent request with the same key may still be writing the record.
        deadline = time.monotonic() + 5.0
        while True:
            try:
                return self.storage.job(job_id, tenant)
            except NotFound:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)

    # -- read ----------------------------------------------------------------------------
    def reconcile(self, rec: JobRecord) -> JobRecord:
        """Catch up a record whose worker died without writing it (killed horse, lost
        machine): RQ knows the job failed."""
        if rec.state.terminal:
            return rec
        if jobqueue.live(self.conn, self._queue, rec.id).status == JobStatus.FAILED:
            job = jobqueue.fetch(self.conn, rec.id)
            reason = endings.rq_failure(job) or "the worker stopped without finishing the job"
            rec = endings.fail_lost(self.conn, self.storage, rec.id, reason) or rec
        return rec

    def present(self, rec: JobRecord, base: str = "") -> JobOut:
        """The API's view of a job: its record, and while it has not ended what RQ knows."""
        live = None if rec.state.terminal else jobqueue.live(self.conn, self._queue, rec.id)
        if live is not None and live.status == JobStatus.FAILED:
            rec = self.reconcile(rec)
        return self.view(rec, live, base)

    async def apresent(self, rec: JobRecord, aconn: aredis.Redis) -> JobOut:
        """:meth:`present` on the event loop (a poll then needs no thread)."""
        live = None if rec.state.terminal else await jobqueue.alive(aconn, self._queue, rec.id)
        if live is not None and live.status == JobStatus.FAILED:
            rec = await run_in_threadpool(self.reconcile, rec)
        return self.view(rec, live)

    def view(self, rec: JobRecord, live: jobqueue.Live | None, base: str = "") -> JobOut:
        """The view of ``rec`` given what RQ said of it (``None``: not asked, it ended)."""
        progress = rec.progress
        position = None
        state = rec.state
        if not state.terminal and live is not None:
            if live.progress:
                progress = Progress.model_validate(live.progress)
            if live.status in (JobStatus.QUEUED, JobStatus.SCHEDULED, JobStatus.DEFERRED):
                state = JobState.queued
                position = live.position
        succeeded = state is JobState.succeeded
        return JobOut(
            id=rec.id,
            state=state,
            drive_log_id=rec.drive_log_id,
            vehicle_id=rec.vehicle_id,
            method=rec.request.method,
            preset=rec.request.preset,
            created_at=rec.created_at,
            started_at=rec.started_at,
            finished_at=rec.finished_at,
            attempts=rec.attempts,
            queue_position=position,
            progress=progress,
            error=rec.error,
            cancel_requested=rec.cancel_requested,
            prior_source=rec.prior_source,
            accepted_at=rec.accepted_at,
            result_url=f"{base}/v1/jobs/{rec.id}/result" if succeeded else None,
            previews_url=f"{base}/v1/jobs/{rec.id}/previews" if succeeded else None,
            webhooks=rec.webhooks,
            verdict=rec.verdict,
            sensor_verdicts=rec.sensor_verdicts,
        )

    # -- cancel --------------------------------------------------------------------------
    def cancel(self, rec: JobRecord) -> JobRecord:
        """Cancel ``rec`` (the caller has checked its tenant)."""
        job_id = rec.id

        def change(r: JobRecord) -> None:
            if r.state.terminal:
                raise Conflict(f"job {job_id} already {r.state.value}")
            r.cancel_requested = True
            if r.state is JobState.queued:
                r.state = JobState.cancelled
                r.finished_at = utcnow()

        # The flag first: a worker that picks the job up from now on sees it.
        jobqueue.request_cancel(self.conn, job_id, self.settings.job_timeout_s * 2)
        try:
            rec = self.storage.update_job(job_id, change)
        except Conflict:
            self.conn.delete(jobqueue.cancel_key(job_id))
            raise
        if rec.state is JobState.cancelled:
            jobqueue.drop_queued(self.conn, job_id)
            endings.announce(self.conn, self.storage, rec)
        return rec

    def delete(self, rec: JobRecord) -> None:
        """Delete an ended job (tenant checked by the caller) and what Redis holds of it. An
        accepted result stays in its vehicle's history, which keeps the poses themselves."""
        job_id = rec.id

        def ended(r: JobRecord) -> None:
            if not r.state.terminal:
                raise Conflict(f"job {job_id} is {r.state.value}; cancel it before deleting it")

        self.storage.delete_job(job_id, ended)
        jobqueue.forget(self.conn, job_id)

    # -- accept --------------------------------------------------------------------------
    def accept(self, rec: JobRecord, override: str | None = None) -> JobRecord:
        """Make ``rec``'s result its vehicle's current calibration (tenant checked by the
        caller); an ``unreliable`` one only with an ``override`` reason."""
        if rec.state is not JobState.succeeded:
            raise Conflict(f"job {rec.id} is {rec.state.value}; a result exists once it succeeded")
        if rec.vehicle_id is None:
            raise Conflict(f"job {rec.id}: its drive log names no vehicle_id")
        result = CalibrationResult.model_validate_json(self.storage.result_path(rec.id).read_text())
        try:
            self.storage.update_vehicle(
                rec.tenant, rec.vehicle_id, lambda v: fleet.accept(v, rec, result, override)
            )
        except fleet.UnreliableResult as exc:
            raise Conflict(f"job {rec.id}: {exc}") from exc
        return self.storage.update_job(rec.id, lambda r: setattr(r, "accepted_at", utcnow()))
