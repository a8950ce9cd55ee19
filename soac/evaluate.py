"""Error of a calibration against the log's ground truth, as the spec defines it."""

from __future__ import annotations

import statistics
from dataclasses import asdict, dataclass

from soac.calibration import Calibration, pose_difference


@dataclass(frozen=True)
class SensorError:
    rotation_deg: float
    translation_cm: float
    time_ms: float


def calibration_errors(
    estimate: Calibration, truth: Calibration, reference: str
) -> dict[str, SensorError]:
    """Per non-reference sensor: angle of ``R_est^T R_gt`` (deg), ``|t_est - t_gt|`` (cm)
    and ``|δ_est - δ_gt|`` (ms)."""
    out: dict[str, SensorError] = {}
    for sid, gt in truth.items():
        if sid == reference or sid not in estimate:
            continue
        rot, trans, dt = pose_difference(estimate[sid], gt)
        out[sid] = SensorError(rot, trans * 100.0, dt * 1e3)
    return out


def median_errors(runs: list[dict[str, SensorError]]) -> dict[str, SensorError]:
    """Per-sensor medians over runs, plus ``overall``: the mean of the sensors' medians
    (the paper's "average over median for each sensor")."""
    sensors = sorted({sid for run in runs for sid in run})
    med: dict[str, SensorError] = {}
    for sid in sensors:
        vals = [run[sid] for run in runs if sid in run]
        med[sid] = SensorError(
            statistics.median(v.rotation_deg for v in vals),
            statistics.median(v.translation_cm for v in vals),
            statistics.median(v.time_ms for v in vals),
        )
    if med:
        med["overall"] = SensorError(
            statistics.fmean(v.rotation_deg for v in med.values()),
            statistics.fmean(v.translation_cm for v in med.values()),
            statistics.fmean(v.time_ms for v in med.values()),
        )
    return med


def errors_json(errors: dict[str, SensorError]) -> dict[str, dict[str, float]]:
    return {sid: asdict(e) for sid, e in errors.items()}
