"""What storage keeps about drive logs, jobs and vehicles (pydantic, written as JSON)."""

from __future__ import annotations

from datetime import UTC, datetime
from enum import StrEnum
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from soac.calib.config import CalibConfig, make_config
from soac.log.schema import SensorPose


def utcnow() -> datetime:
    return datetime.now(UTC)


class JobState(StrEnum):
    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"

    @property
    def terminal(self) -> bool:
        return self in (JobState.succeeded, JobState.failed, JobState.cancelled)


class DriveLogState(StrEnum):
    validating = "validating"
    """Stored as sent; the validation queue has yet to unpack and check it."""
    ready = "ready"
    """Valid and unpacked: jobs may use it."""
    invalid = "invalid"
    """Refused: ``problems`` says why; nothing of it is kept but its record."""


class _Record(BaseModel):
    model_config = ConfigDict(extra="ignore")


class LogProblem(_Record):
    where: str
    message: str
    severity: str = "error"


class SensorSummaryOut(_Record):
    id: str
    type: str
    frames: int
    dropped: int
    rate_hz: float
    detail: str


class LogSummaryOut(_Record):
    """The validator's summary of an accepted drive log."""

    sensors: list[SensorSummaryOut]
    duration_s: float
    trajectory_span_s: float
    trajectory_poses: int
    coverage: float
    distance_m: float
    mean_speed_mps: float
    speed_variation: float
    heading_change_deg: float
    has_ground_truth: bool


class DriveLogRecord(_Record):
    id: str
    tenant: str
    state: DriveLogState = DriveLogState.ready
    """Records written before validation was a job of its own are all ``ready``."""
    name: str | None = None
    """The manifest's, once validated."""
    vehicle_id: str | None = None
    reference_sensor: str | None = None
    size_bytes: int
    """Bytes of the upload as sent (the archive or recording)."""
    stored_bytes: int | None = None
    """Bytes the unpacked log takes in storage, counted against the tenant's cap; ``None``
    on a record written before they were counted (its ``size_bytes`` counts instead)."""
    created_at: datetime
    validated_at: datetime | None = None
    summary: LogSummaryOut | None = None
    """What the log holds, once ``ready``."""
    warnings: list[str] = Field(default_factory=list)
    problems: list[LogProblem] = Field(default_factory=list)
    """Why an ``invalid`` log was refused, every problem found."""


class Progress(_Record):
    """The optimizer's last report (``soac.calib.progress.ProgressEvent``)."""

    phase: str = "queued"
    epoch: int = 0
    epochs: int = 0
    step: int = 0
    steps: int = 0
    fraction: float = 0.0
    elapsed_s: float = 0.0
    eta_s: float | None = None
    losses: dict[str, float] = Field(default_factory=dict)
    estimates: dict[str, dict[str, Any]] = Field(default_factory=dict)
    message: str = ""


class WebhookStatus(_Record):
    delivery_id: str
    event: str
    url: str
    attempts: int = 0
    delivered: bool = False
    gave_up: bool = False
    last_status: int | None = None
    last_error: str | None = None
    updated_at: datetime = Field(default_factory=utcnow)


class JobRequestRecord(_Record):
    """The accepted request of a job, normalised (what idempotency compares)."""

    drive_log_id: str
    method: Literal["soac", "moisst"] = "soac"
    preset: str = "cpu"
    config: dict[str, Any] = Field(default_factory=dict)
    priors: dict[str, SensorPose] | None = None
    callback_url: str | None = None

    def calib_config(self) -> CalibConfig:
        """The optimizer's configuration: the preset with the overrides and the method
        (raises :class:`soac.calib.config.ConfigError` naming the bad field). The device is
        left to the worker, whatever a request asked."""
        overrides = {k: v for k, v in self.config.items() if k != "device"}
        return make_config(self.preset, {**overrides, "method": self.method})


class JobRecord(_Record):
    id: str
    tenant: str
    drive_log_id: str
    vehicle_id: str | None
    request: JobRequestRecord
    state: JobState = JobState.queued
    created_at: datetime = Field(default_factory=utcnow)
    started_at: datetime | None = None
    finished_at: datetime | None = None
    attempts: int = 0
    """Attempts that started on a worker (a retried job resumes from its checkpoint)."""
    worker: str | None = None
    cancel_requested: bool = False
    prior_source: str | None = None
    """``request``, ``vehicle`` or ``log``: where the starting calibration came from."""
    progress: Progress | None = None
    """Final progress once the job ended; while it runs the worker's RQ meta holds it."""
    error: str | None = None
    previews: list[str] = Field(default_factory=list)
    preview_frames: dict[str, list[int]] = Field(default_factory=dict)
    """Per camera in ``previews``, the frames with a prior and a calibrated panel each."""
    accepted_at: datetime | None = None
    webhooks: list[WebhookStatus] = Field(default_factory=list)
    verdict: str | None = None
    """The result's overall trust verdict (``ok``, ``review``, ``unreliable``)."""
    sensor_verdicts: dict[str, str] = Field(default_factory=dict)


class VehicleCalibration(_Record):
    """A result made a vehicle's current calibration by ``POST /v1/jobs/{id}:accept``."""

    job_id: str
    drive_log_id: str
    accepted_at: datetime
    sensors: dict[str, SensorPose]
    verdict: str | None = None
    """The result's trust verdict when it was accepted."""
    override: str | None = None
    """Why an ``unreliable`` result was accepted anyway; ``None`` when no override was needed."""


class VehicleRecord(_Record):
    vehicle_id: str
    tenant: str
    current: VehicleCalibration | None = None
    history: list[VehicleCalibration] = Field(default_factory=list)
    """Every accepted calibration, oldest first (the current one last)."""


class TenantRecord(_Record):
    tenant: str
    webhook_secret: str
    """``whsec_`` + base64 key of the Standard Webhooks signature."""
    previous_webhook_secret: str | None = None
    """The secret before the last rotation: deliveries are signed with it too for
    ``SOAC_WEBHOOK_ROTATION_OVERLAP_S`` after ``rotated_at``, so receivers can switch over."""
    rotated_at: datetime | None = None
    created_at: datetime = Field(default_factory=utcnow)


class ApiKeyRecord(_Record):
    key_id: str
    tenant: str
    sha256: str
    created_at: datetime = Field(default_factory=utcnow)
