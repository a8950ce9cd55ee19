"""``/v1/vehicles``: a vehicle's calibration history; ``/v1/webhook-secret``."""

from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException

from service import auth
from service.deps import UNAUTHORIZED, Parts, parts, tenant
from service.problems import Problem
from service.records import VehicleCalibration
from service.schemas import (
    DriftOut,
    VehicleCalibrationOut,
    VehicleHistory,
    WebhookSecret,
)
from service.storage import NotFound
from soac.calibration import pose_difference

router = APIRouter(tags=["fleet"], responses=UNAUTHORIZED)


@router.get(
    "/v1/vehicles/{vehicle_id}/calibrations",
    response_model=VehicleHistory,
    responses={404: {"model": Problem}},
    summary="Accepted calibrations of a vehicle (newest first) and its jobs",
)
def vehicle_calibrations(
    vehicle_id: str, who: str = Depends(tenant), p: Parts = Depends(parts)
) -> VehicleHistory:
    try:
        vehicle = p.storage.vehicle(who, vehicle_id)
    except NotFound as exc:
        raise HTTPException(404, str(exc)) from exc
    index = p.storage.index
    ids = index.ids(index.jobs_key(who, vehicle_id=vehicle_id))
    jobs = [i for i in ids if p.storage.has_job(i)]
    if vehicle.current is None and not vehicle.history and not jobs:
        raise HTTPException(404, f"vehicle {vehicle_id!r} not found")
    current_id = vehicle.current.job_id if vehicle.current else None
    first = vehicle.history[0] if vehicle.history else None
    return VehicleHistory(
        vehicle_id=vehicle_id,
        current=vehicle.current,
        calibrations=[
            VehicleCalibrationOut(
                **c.model_dump(),
                current=(i == len(vehicle.history) - 1 and c.job_id == current_id),
                drift_from_first=_drift(c, first),
            )
            for i, c in reversed(list(enumerate(vehicle.history)))
        ],
        jobs=jobs,
    )


def _drift(cal: VehicleCalibration, first: VehicleCalibration | None) -> dict[str, DriftOut]:
    if first is None:
        return {}
    out = {}
    for sid, pose in cal.sensors.items():
        if sid in first.sensors:
            rot, trans, dt = pose_difference(pose, first.sensors[sid])
            out[sid] = DriftOut(rotation_deg=rot, translation_m=trans, time_offset_ms=dt * 1e3)
    return out


@router.get(
    "/v1/webhook-secret",
    response_model=WebhookSecret,
    tags=["webhooks"],
    summary="The key that signs this tenant's webhooks (Standard Webhooks, whsec_…)",
)
def webhook_secret(who: str = Depends(tenant), p: Parts = Depends(parts)) -> WebhookSecret:
    return WebhookSecret(tenant=who, secret=p.storage.tenant(who).webhook_secret)


@router.post(
    "/v1/webhook-secret:rotate",
    response_model=WebhookSecret,
    responses={413: {"model": Problem, "description": "a body over SOAC_MAX_JSON_BYTES"}},
    tags=["webhooks"],
    summary="A new signing key; the old one signs beside it for SOAC_WEBHOOK_ROTATION_OVERLAP_S",
)
def rotate_webhook_secret(who: str = Depends(tenant), p: Parts = Depends(parts)) -> WebhookSecret:
    rec = auth.rotate_webhook_secret(p.storage, who)
    return WebhookSecret(tenant=who, secret=rec.webhook_secret)
