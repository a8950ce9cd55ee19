"""Request and response bodies of the REST API (pydantic v2, with OpenAPI examples)."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import AnyHttpUrl, BaseModel, ConfigDict, Field

from service.records import (
    DriveLogRecord,
    JobState,
    Progress,
    VehicleCalibration,
    WebhookStatus,
)
from soac.log.schema import SensorPose

_POSE_EXAMPLE = {
    "translation": [0.021, -0.848, -0.309],
    "rotation": [0.5003, 0.4998, -0.5001, 0.4998],
    "time_offset_s": 0.0118,
}


class DriveLogOut(DriveLogRecord):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "id": "log_5f0c2a9e1b7d4c3a",
                    "tenant": "fleet-a",
                    "name": "urban-loop-0007",
                    "vehicle_id": "veh-042",
                    "reference_sensor": "cam_front",
                    "size_bytes": 48211034,
                    "created_at": "2026-12-13T12:00:00Z",
                    "summary": {
                        "sensors": [
                            {
                                "id": "cam_front",
                                "type": "camera",
                                "frames": 40,
                                "dropped": 0,
                                "rate_hz": 10.0,
                                "detail": "320x192",
                            }
                        ],
                        "duration_s": 3.9,
                        "trajectory_span_s": 4.4,
                        "trajectory_poses": 89,
                        "coverage": 1.0,
                        "distance_m": 31.2,
                        "mean_speed_mps": 8.0,
                        "speed_variation": 0.12,
                        "heading_change_deg": 21.0,
                        "has_ground_truth": False,
                    },
                    "warnings": [],
                }
            ]
        }
    )


class DriveLogPage(BaseModel):
    items: list[DriveLogOut]
    total: int
    next_page_token: str | None = Field(
        None, description="page_token of the next page; null at the end"
    )


class JobCreate(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "drive_log_id": "log_5f0c2a9e1b7d4c3a",
                    "method": "soac",
                    "preset": "gpu",
                    "config": {"epochs": 20},
                    "priors": {"lidar_top": _POSE_EXAMPLE},
                    "callback_url": "https://fleet.example.com/hooks/soac",
                }
            ]
        },
    )

    drive_log_id: str = Field(description="id returned by POST /v1/drive-logs")
    method: Literal["soac", "moisst"] = Field("soac", description="SOAC or the MOISST baseline")
    preset: Literal["paper", "cpu", "gpu"] = Field(
        "cpu", description="optimizer preset: the paper's values, sized for 2 CPU cores, or GPU"
    )
    config: dict[str, Any] = Field(
        default_factory=dict, description="overrides of the preset's CalibConfig fields"
    )
    priors: dict[str, SensorPose] | None = Field(
        None,
        description="starting T_ref_s and offsets per sensor; without them the vehicle's "
        "current calibration, else the log's priors",
    )
    callback_url: AnyHttpUrl | None = Field(
        None, description="receives signed webhooks (Standard Webhooks) on success and failure"
    )


class JobOut(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "id": "job_9a1f3c0e7b2d4a68",
                    "state": "running",
                    "drive_log_id": "log_5f0c2a9e1b7d4c3a",
                    "vehicle_id": "veh-042",
                    "method": "soac",
                    "preset": "gpu",
                    "created_at": "2026-12-13T12:00:05Z",
                    "started_at": "2026-12-13T12:00:07Z",
                    "finished_at": None,
                    "attempts": 1,
                    "queue_position": None,
                    "progress": {
                        "phase": "train",
                        "epoch": 3,
                        "epochs": 20,
                        "step": 310,
                        "steps": 2000,
                        "fraction": 0.155,
                        "elapsed_s": 61.2,
                        "eta_s": 333.6,
                        "losses": {"rgb": 0.0123, "lidar": 0.31},
                        "estimates": {"lidar_top": _POSE_EXAMPLE},
                        "message": "",
                    },
                    "error": None,
                    "cancel_requested": False,
                    "prior_source": "vehicle",
                    "accepted_at": None,
                    "result_url": None,
                    "previews_url": None,
                    "webhooks": [],
                }
            ]
        }
    )

    id: str
    state: JobState
    drive_log_id: str
    vehicle_id: str | None
    method: str
    preset: str
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    attempts: int
    queue_position: int | None = Field(None, description="0 is next; null unless queued")
    progress: Progress | None
    error: str | None
    cancel_requested: bool
    prior_source: str | None
    accepted_at: datetime | None
    result_url: str | None
    previews_url: str | None
    webhooks: list[WebhookStatus]
    verdict: str | None = Field(
        None, description="the result's trust verdict once succeeded: ok, review or unreliable"
    )
    sensor_verdicts: dict[str, str] = Field(
        default_factory=dict, description="per-sensor verdicts once succeeded"
    )


class AcceptIn(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [{"override": "checked the LiDAR overlay by hand; the rig was re-mounted"}]
        },
    )

    override: str | None = Field(
        None,
        min_length=3,
        max_length=500,
        description="why a result whose verdict is unreliable is accepted anyway; "
        "without it such a result is refused (409)",
    )


class JobPage(BaseModel):
    items: list[JobOut]
    total: int
    next_page_token: str | None = Field(
        None, description="page_token of the next page; null at the end"
    )


class PreviewFrameOut(BaseModel):
    frame: int = Field(description="index of the camera's frame in the drive log")
    prior_url: str = Field(description="the LiDAR projected with the job's starting calibration")
    calibrated_url: str = Field(description="the LiDAR projected with the result")


class PreviewOut(BaseModel):
    sensor: str
    url: str = Field(description="prior above result, for the middle one of ``frames``")
    frames: list[PreviewFrameOut] = Field(default_factory=list)


class LossPoint(BaseModel):
    step: int
    epoch: int
    elapsed_s: float
    losses: dict[str, float]


class LossHistoryOut(BaseModel):
    job_id: str
    stride: int = Field(description="every stride-th training step is kept")
    points: list[LossPoint] = Field(description="in step order; empty until training reports")


class PreviewList(BaseModel):
    job_id: str
    previews: list[PreviewOut]


class DriftOut(BaseModel):
    rotation_deg: float
    translation_m: float
    time_offset_ms: float


class VehicleCalibrationOut(VehicleCalibration):
    current: bool = False
    drift_from_first: dict[str, DriftOut] = Field(
        default_factory=dict,
        description="per sensor, how far this calibration is from the vehicle's first accepted",
    )


class VehicleHistory(BaseModel):
    vehicle_id: str
    current: VehicleCalibration | None
    calibrations: list[VehicleCalibrationOut] = Field(description="newest first")
    jobs: list[str] = Field(description="ids of this vehicle's jobs, newest first")


class WebhookSecret(BaseModel):
    tenant: str
    secret: str = Field(description="whsec_… key that signs this tenant's webhooks")


class Health(BaseModel):
    status: Literal["ok", "unavailable"]
    checks: dict[str, str] = Field(default_factory=dict)
