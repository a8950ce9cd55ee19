"""``/v1/vehicles``: a vehicle's calibration history; ``/v1/webhook-secret``."""

from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException

from service.deps import Parts, parts, tenant
from service.schemas import ErrorOut, VehicleCalibrationOut, VehicleHistory, WebhookSecret
from service.storage import NotFound

router = APIRouter(tags=["fleet"])


@router.get(
    "/v1/vehicles/{vehicle_id}/calibrations",
    response_model=VehicleHistory,
    responses={404: {"model": ErrorOut}},
    summary="Accepted calibrations of a vehicle (newest first) and its jobs",
)
def vehicle_calibrations(
    vehicle_id: str, who: str = Depends(tenant), p: Parts = Depends(parts)
) -> VehicleHistory:
    try:
        vehicle = p.storage.vehicle(who, vehicle_id)
    except NotFound as exc:
        raise HTTPException(404, str(exc)) from exc
    jobs = [j.id for j in p.storage.jobs(who) if j.vehicle_id == vehicle_id]
    if vehicle.current is None and not vehicle.history and not jobs:
        raise HTTPException(404, f"vehicle {vehicle_id!r} not found")
    current_id = vehicle.current.job_id if vehicle.current else None
    return VehicleHistory(
        vehicle_id=vehicle_id,
        current=vehicle.current,
        calibrations=[
            VehicleCalibrationOut(
                **c.model_dump(), current=(i == len(vehicle.history) - 1 and c.job_id == current_id)
            )
            for i, c in reversed(list(enumerate(vehicle.history)))
        ],
        jobs=jobs,
    )


@router.get(
    "/v1/webhook-secret",
    response_model=WebhookSecret,
    tags=["webhooks"],
    summary="The key that signs this tenant's webhooks (Standard Webhooks, whsec_…)",
)
def webhook_secret(who: str = Depends(tenant), p: Parts = Depends(parts)) -> WebhookSecret:
    return WebhookSecret(tenant=who, secret=p.storage.tenant(who).webhook_secret)
