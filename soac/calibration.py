"""Named calibrations of a log and the spec's calibration-result document.

A calibration maps every sensor id to its ``T_ref_s`` and ``δ_s`` (:class:`SensorPose`).
Command lines name one as ``prior``, ``ground-truth`` or the path of a result JSON file.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from pydantic import ValidationError

from soac.geometry.se3 import rotation_angle_deg
from soac.log.drivelog import DriveLog
from soac.log.poses import pose_to_matrix
from soac.log.problems import problems_from_validation_error
from soac.log.schema import CalibrationResult, ChangeFromPrior, SensorPose, SensorResult

Calibration = dict[str, SensorPose]


class CalibrationSourceError(ValueError):
    """A calibration that cannot be had from the named source."""


def pose_difference(a: SensorPose, b: SensorPose) -> tuple[float, float, float]:
    """Rotation (deg), translation (m) and time (s) differences between two poses."""
    Ta, Tb = pose_to_matrix(a), pose_to_matrix(b)
    rot = float(rotation_angle_deg(Ta[:3, :3], Tb[:3, :3]))
    trans = float(torch.linalg.norm(Ta[:3, 3] - Tb[:3, 3]))
    return rot, trans, abs(a.time_offset_s - b.time_offset_s)


def build_result(
    log: DriveLog,
    estimate: Calibration,
    *,
    method: str,
    runtime_s: float,
    device: str,
    quality: dict[str, dict[str, Any]] | None = None,
    prior: Calibration | None = None,
    **extra: Any,
) -> CalibrationResult:
    """The spec's result for ``estimate``; ``prior`` defaults to the log's priors."""
    prior = prior or log.priors()
    sensors: dict[str, SensorResult] = {}
    for s in log.manifest.sensors:
        pose = SensorPose.identity() if s.id == log.reference else estimate[s.id]
        rot, trans, dt = pose_difference(pose, prior[s.id])
        sensors[s.id] = SensorResult(
            translation=pose.translation,
            rotation=pose.rotation,
            matrix=pose_to_matrix(pose).tolist(),
            time_offset_s=pose.time_offset_s,
            change_from_prior=ChangeFromPrior(
                rotation_deg=rot, translation_m=trans, time_offset_ms=dt * 1e3
            ),
            quality=(quality or {}).get(s.id, {}),
        )
    return CalibrationResult(
        drive_log=log.name,
        vehicle_id=log.manifest.vehicle_id,
        method=method,
        reference_sensor=log.reference,
        sensors=sensors,
        runtime_s=runtime_s,
        device=device,
        **extra,
    )


def read_result(path: Path) -> CalibrationResult:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CalibrationSourceError(f"{path}: not a readable JSON file ({exc})") from exc
    try:
        return CalibrationResult.model_validate(data)
    except ValidationError as exc:
        lines = "; ".join(f"{p.where}: {p.message}" for p in problems_from_validation_error(exc))
        raise CalibrationSourceError(f"{path}: not a calibration result ({lines})") from exc


def calibration_from(source: str | Path, log: DriveLog) -> tuple[str, Calibration]:
    """``(label, calibration)`` named by ``prior``, ``ground-truth`` or a result file path."""
    if str(source) == "prior":
        return "prior", log.priors()
    if str(source) == "ground-truth":
        gt = log.ground_truth()
        if gt is None:
            raise CalibrationSourceError(f"drive log {log.name!r} has no ground_truth")
        missing = [s.id for s in log.manifest.sensors if s.id not in gt]
        if missing:
            raise CalibrationSourceError(f"ground_truth lacks sensors {', '.join(missing)}")
        return "ground truth", gt
    result = read_result(Path(source))
    missing = [s.id for s in log.manifest.sensors if s.id not in result.sensors]
    if missing:
        raise CalibrationSourceError(f"{source}: result lacks sensors {', '.join(missing)}")
    return result.method, {sid: r.pose() for sid, r in result.sensors.items()}
