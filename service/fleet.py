"""Vehicles: where a job's starting calibration comes from, and how far a result drifts."""

from __future__ import annotations

from typing import Any

from service.records import JobRecord, VehicleCalibration, VehicleRecord, utcnow
from soac.calibration import pose_difference
from soac.log.drivelog import DriveLog
from soac.log.schema import CalibrationResult, SensorPose


def starting_priors(
    log: DriveLog, requested: dict[str, SensorPose] | None, vehicle: VehicleRecord | None
) -> tuple[dict[str, SensorPose], str]:
    """The calibration a job starts from and its source.

    A request's priors win (sensors it leaves out keep the log's); without them the vehicle's
    current calibration is used for the sensors it knows; otherwise the log's own priors.
    """
    priors = log.priors()
    if requested:
        unknown = sorted(set(requested) - set(priors))
        if unknown:
            raise ValueError(f"priors: sensor(s) {', '.join(unknown)} are not in the drive log")
        priors.update(requested)
        return priors, "request"
    if vehicle is not None and vehicle.current is not None:
        shared = set(vehicle.current.sensors) & set(priors)
        if shared:
            for sid in shared:
                priors[sid] = vehicle.current.sensors[sid]
            return priors, "vehicle"
    return priors, "log"


def result_poses(result: CalibrationResult) -> dict[str, SensorPose]:
    return {sid: s.pose() for sid, s in result.sensors.items()}


def drift(result: CalibrationResult, current: VehicleCalibration | None) -> dict[str, Any] | None:
    """Per sensor, how far ``result`` is from the vehicle's current calibration."""
    if current is None:
        return None
    sensors: dict[str, dict[str, float]] = {}
    for sid, pose in result_poses(result).items():
        ref = current.sensors.get(sid)
        if ref is None:
            continue
        rot, trans, dt = pose_difference(pose, ref)
        sensors[sid] = {"rotation_deg": rot, "translation_m": trans, "time_offset_ms": dt * 1e3}
    return {
        "from_job": current.job_id,
        "accepted_at": current.accepted_at.isoformat(),
        "sensors": sensors,
    }


class UnreliableResult(ValueError):
    """A result whose verdict is ``unreliable``, accepted without an override."""


def unreliable_reasons(result: CalibrationResult) -> list[str]:
    """``sensor: first reason`` for every sensor whose verdict is ``unreliable``."""
    return [
        f"{sid}: {(s.quality.get('reasons') or ['unreliable'])[0]}"
        for sid, s in result.sensors.items()
        if s.quality.get("verdict") == "unreliable"
    ]


def accept(
    vehicle: VehicleRecord,
    job: JobRecord,
    result: CalibrationResult,
    override: str | None = None,
) -> None:
    """Make ``result`` the vehicle's current calibration.

    An ``unreliable`` result is refused unless ``override`` says why it is accepted anyway;
    the override is kept in the vehicle's history.
    """
    bad = unreliable_reasons(result)
    if bad and not override:
        raise UnreliableResult(
            "the result's verdict is unreliable ("
            + "; ".join(bad)
            + "); accept with an override and a reason to make it current anyway"
        )
    cal = VehicleCalibration(
        job_id=job.id,
        drive_log_id=job.drive_log_id,
        accepted_at=utcnow(),
        sensors=result_poses(result),
        verdict=(result.model_extra or {}).get("verdict"),
        override=override if bad else None,
    )
    vehicle.current = cal
    vehicle.history.append(cal)
