"""Where a job starts from, and drift from the vehicle's current calibration."""

from __future__ import annotations

from pathlib import Path

import pytest

from service.fleet import accept, drift, starting_priors
from service.records import JobRecord, JobRequestRecord, VehicleRecord
from soac.calibration import build_result
from soac.log import read_log
from soac.log.schema import SensorPose


def test_request_then_vehicle_then_log(tiny_log: Path) -> None:
    log = read_log(tiny_log)
    pose = SensorPose(translation=[1, 2, 3], rotation=[1, 0, 0, 0], time_offset_s=0.05)
    priors, src = starting_priors(log, {"lidar_top": pose}, None)
    assert src == "request" and priors["lidar_top"] == pose
    assert priors["cam_left"] == log.priors()["cam_left"]
    with pytest.raises(ValueError, match="radar"):
        starting_priors(log, {"radar": pose}, None)

    vehicle = VehicleRecord(vehicle_id="veh-001", tenant="acme")
    assert starting_priors(log, None, vehicle)[1] == "log"
    estimate = {**log.priors(), "cam_left": pose}
    result = build_result(log, estimate, method="soac", runtime_s=1.0, device="cpu")
    job = JobRecord(
        id="job_1", tenant="acme", drive_log_id="log_1", vehicle_id="veh-001",
        request=JobRequestRecord(drive_log_id="log_1"),
    )  # fmt: skip
    accept(vehicle, job, result)
    priors, src = starting_priors(log, None, vehicle)
    assert src == "vehicle" and priors["cam_left"] == pose
    assert starting_priors(log, {"lidar_top": pose}, vehicle)[1] == "request"

    same = drift(result, vehicle.current)
    assert same["from_job"] == "job_1"
    assert all(v["rotation_deg"] < 1e-4 and v["translation_m"] < 1e-6
               for v in same["sensors"].values())  # fmt: skip
    moved = build_result(log, log.priors(), method="soac", runtime_s=1.0, device="cpu")
    d = drift(moved, vehicle.current)["sensors"]["cam_left"]
    assert d["translation_m"] > 0.5 and d["time_offset_ms"] == pytest.approx(40.0)
    assert drift(moved, None) is None


def test_unreliable_result_needs_an_override(tiny_log: Path) -> None:
    from service.fleet import UnreliableResult

    log = read_log(tiny_log)
    quality = {
        "cam_left": {"verdict": "review", "reasons": ["uncertain"]},
        "lidar_top": {"verdict": "unreliable", "reasons": ["correction at its bound (time)"]},
    }
    result = build_result(
        log, log.priors(), method="soac", runtime_s=1.0, device="cpu", quality=quality,
        verdict="unreliable",
    )  # fmt: skip
    job = JobRecord(
        id="job_2", tenant="acme", drive_log_id="log_1", vehicle_id="veh-001",
        request=JobRequestRecord(drive_log_id="log_1"),
    )  # fmt: skip
    vehicle = VehicleRecord(vehicle_id="veh-001", tenant="acme")
    with pytest.raises(UnreliableResult, match=r"lidar_top: correction at its bound"):
        accept(vehicle, job, result)
    assert vehicle.current is None and vehicle.history == []
    accept(vehicle, job, result, override="re-mounted, checked by hand")
    assert vehicle.current is not None and vehicle.current.override == "re-mounted, checked by hand"
    assert vehicle.current.verdict == "unreliable"
    # A result that is merely worth a review needs no override, and records none.
    quality["lidar_top"] = {"verdict": "review", "reasons": ["open scene"]}
    fine = build_result(
        log, log.priors(), method="soac", runtime_s=1.0, device="cpu", quality=quality,
        verdict="review",
    )  # fmt: skip
    accept(vehicle, job, fine, override="not needed")
    assert vehicle.current.override is None and vehicle.current.verdict == "review"
