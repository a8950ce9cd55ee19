from __future__ import annotations

import json
from pathlib import Path

import pytest

from soac.calibration import (
    CalibrationSourceError,
    build_result,
    calibration_from,
    read_result,
)
from soac.evaluate import calibration_errors, median_errors
from soac.log import SensorPose, read_log
from soac.perturb import perturb_manifest


def test_ground_truth_has_no_error(tiny_log: Path) -> None:
    log = read_log(tiny_log)
    _, gt = calibration_from("ground-truth", log)
    errors = calibration_errors(gt, gt, log.reference)
    assert set(errors) == {"cam_left", "lidar_top"}
    assert all(
        e.rotation_deg < 1e-6 and e.translation_cm < 1e-9 and e.time_ms < 1e-9
        for e in errors.values()
    )


def test_prior_error_of_tiny_log(tiny_log: Path) -> None:
    log = read_log(tiny_log)
    _, prior = calibration_from("prior", log)
    _, gt = calibration_from("ground-truth", log)
    e = calibration_errors(prior, gt, log.reference)
    assert e["cam_left"].translation_cm == pytest.approx(100 * (0.02**2 + 0.01**2) ** 0.5)
    assert e["cam_left"].time_ms == pytest.approx(2.0)
    assert e["lidar_top"].rotation_deg == pytest.approx(0.0, abs=1e-6)


def test_result_round_trip_and_evaluation(tiny_log: Path, tmp_path: Path) -> None:
    log = read_log(tiny_log)
    m = perturb_manifest(log.manifest, 5.0, 0.5, 100.0, seed=0)
    estimate = {s.id: s.prior for s in m.sensors}
    result = build_result(
        log,
        estimate,
        method="soac",
        runtime_s=1.5,
        device="cpu",
        quality={"lidar_top": {"verdict": "ok"}},
    )
    assert set(result.sensors) == {"cam_front", "cam_left", "lidar_top"}
    ref = result.sensors["cam_front"]
    assert ref.matrix == [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    assert result.sensors["lidar_top"].quality == {"verdict": "ok"}
    moved = [
        a - b
        for a, b in zip(
            estimate["cam_left"].translation, log.priors()["cam_left"].translation, strict=True
        )
    ]
    assert result.sensors["cam_left"].change_from_prior.translation_m == pytest.approx(
        sum(v * v for v in moved) ** 0.5, abs=1e-9
    )
    assert result.sensors["cam_left"].change_from_prior.time_offset_ms == pytest.approx(
        abs(estimate["cam_left"].time_offset_s - 0.01) * 1e3, abs=1e-9
    )
    path = tmp_path / "result.json"
    data = result.model_dump(mode="json")
    data["extra_field_from_a_newer_producer"] = {"x": 1}
    path.write_text(json.dumps(data))
    label, calib = calibration_from(str(path), log)
    assert label == "soac"
    _, gt = calibration_from("ground-truth", log)
    errors = calibration_errors(calib, gt, log.reference)
    assert errors["cam_left"].time_ms == pytest.approx(100.0, abs=1e-6)
    assert read_result(path).format == "soac.calibration-result"


def test_bad_result_file_is_named(tiny_log: Path, tmp_path: Path) -> None:
    log = read_log(tiny_log)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "soac.calibration-result", "version": 1}))
    with pytest.raises(CalibrationSourceError, match=r"bad\.json: not a calibration result"):
        calibration_from(str(bad), log)
    with pytest.raises(CalibrationSourceError, match="not a readable JSON"):
        calibration_from(str(tmp_path / "missing.json"), log)


def test_medians_and_overall() -> None:
    from soac.evaluate import SensorError

    runs = [
        {"a": SensorError(1, 10, 5), "b": SensorError(2, 20, 1)},
        {"a": SensorError(3, 30, 7), "b": SensorError(4, 40, 3)},
        {"a": SensorError(2, 20, 6), "b": SensorError(6, 60, 2)},
    ]
    med = median_errors(runs)
    assert med["a"] == SensorError(2, 20, 6)
    assert med["b"] == SensorError(4, 40, 2)
    assert med["overall"] == SensorError(3, 30, 4)


def test_reference_is_identity_in_results(tiny_log: Path) -> None:
    log = read_log(tiny_log)
    est = dict(log.priors())
    est["cam_front"] = SensorPose(translation=[1, 1, 1], rotation=[1, 0, 0, 0], time_offset_s=1)
    result = build_result(log, est, method="x", runtime_s=0.0, device="cpu")
    assert result.sensors["cam_front"].translation == [0.0, 0.0, 0.0]
