"""The validation report's exact words and edges: manifest size and encoding, the sensors
still checked when the manifest is invalid, quaternion tolerance, coverage per sensor,
and the warnings about files no part of the log names."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from soac.log import validate_log
from soac.log.problems import Problem
from soac.log.validate import MAX_LISTED_EXTRAS, MAX_MANIFEST_BYTES, ValidationReport
from tests.helpers import T0, edit_manifest, write_tiny_log

FRAMES = "sensors/cam_left/frames.csv"


def _problems(root: Path, **kw: Any) -> list[tuple[str, str, str]]:
    return [(p.where, p.message, p.severity) for p in validate_log(root, **kw).problems]


def _errors(root: Path, **kw: Any) -> list[tuple[str, str]]:
    return [(p.where, p.message) for p in validate_log(root, **kw).errors]


def test_a_path_that_is_not_a_folder(tmp_path: Path) -> None:
    report = validate_log(tmp_path / "nowhere")
    assert [(p.where, p.message) for p in report.problems] == [
        (str(tmp_path / "nowhere"), "not a folder")
    ]
    assert report.log is None and not report.ok


def test_report_sorts_errors_from_warnings() -> None:
    report = ValidationReport(
        problems=[Problem("a", "bad"), Problem("b", "odd", "warning"), Problem("c", "worse")]
    )
    assert [p.where for p in report.errors] == ["a", "c"]
    assert [p.where for p in report.warnings] == ["b"]
    assert not report.ok
    assert not ValidationReport().ok  # no problems, but no log either


# --- manifest.json -----------------------------------------------------------------------


def _pad_manifest(root: Path, size: int) -> None:
    text = json.dumps(json.loads((root / "manifest.json").read_text()))
    (root / "manifest.json").write_text(text + " " * (size - len(text)))
    assert (root / "manifest.json").stat().st_size == size


def test_manifest_size_cap_is_exact(tiny_log: Path) -> None:
    _pad_manifest(tiny_log, MAX_MANIFEST_BYTES)
    assert validate_log(tiny_log).ok
    _pad_manifest(tiny_log, MAX_MANIFEST_BYTES + 1)
    assert _errors(tiny_log) == [("manifest.json", "larger than 4194304 bytes")]


def test_manifest_file_missing(tiny_log: Path) -> None:
    (tiny_log / "manifest.json").unlink()
    assert _errors(tiny_log) == [("manifest.json", "file is missing")]


def test_manifest_not_utf8_not_json_not_an_object(tiny_log: Path) -> None:
    path = tiny_log / "manifest.json"
    path.write_bytes(b'{"name": "\xff"}')
    assert _errors(tiny_log)[0] == ("manifest.json", "not UTF-8 (invalid start byte)")
    path.write_text('{\n  "name": "x",\n  oops\n}')
    where, message = _errors(tiny_log)[0]
    assert where == "manifest.json:3" and message.startswith("not valid JSON (Expecting")
    path.write_text("[1, 2]")
    assert _errors(tiny_log)[0] == ("manifest.json", "must hold a JSON object")
    assert validate_log(tiny_log).log is None


def _break_manifest_and_set(root: Path, **cam_left: Any) -> None:
    """An invalid manifest (a bad vehicle id) whose cam_left entry is changed as given."""

    def change(d: dict[str, Any]) -> None:
        d["vehicle_id"] = "no spaces allowed"
        d["sensors"][1].update(cam_left)

    edit_manifest(root, change)


def _frame_errors(root: Path, label: str = FRAMES) -> list[str]:
    return [m for w, m in _errors(root) if w.startswith(label)]


def test_files_are_checked_when_the_manifest_is_invalid(tiny_log: Path) -> None:
    Image.new("RGB", (31, 24)).save(sorted((tiny_log / "sensors/cam_left/images").iterdir())[0])
    _break_manifest_and_set(tiny_log)
    errors = _errors(tiny_log)
    assert "vehicle_id" in [w for w, _ in errors]
    frame = [(w, m) for w, m in errors if w.startswith(f"{FRAMES}:2 (")]
    assert len(frame) == 1 and "the manifest says 32x24" in frame[0][1], errors


def test_invalid_manifest_sizes_within_bounds_are_still_used(tiny_log: Path) -> None:
    for width, height, checked in [
        (16, 24, True),
        (15, 24, False),
        (8192, 24, True),
        (8193, 24, False),
        (32, 16, True),
        (32, 15, False),
        (32, 8192, True),
        (32, 8193, False),
        (32.0, 24, False),
        ("32", 24, False),
    ]:
        _break_manifest_and_set(tiny_log, width=width, height=height)
        says = [m for m in _frame_errors(tiny_log) if "the manifest says" in m]
        if not checked:
            assert says == [], (width, height)
        elif (width, height) != (32, 24):
            assert len(says) == 3 and f"the manifest says {width}x{height}" in says[0], says


def test_invalid_manifest_without_sizes_still_checks_mask_paths(tmp_path: Path) -> None:
    root = write_tiny_log(tmp_path / "log", masks=True)
    lines = (root / FRAMES).read_text().splitlines()
    cells = lines[1].split(",")
    lines[1] = ",".join([cells[0], cells[1], "../../escape.png"])
    (root / FRAMES).write_text("\n".join(lines) + "\n")
    _break_manifest_and_set(root, width=1)
    assert any("leaves the sensor folder" in m for m in _frame_errors(root))


def test_only_recognisable_sensors_of_an_invalid_manifest_are_checked(tiny_log: Path) -> None:
    """Each entry that cannot be a sensor is skipped, and only that one."""
    (tiny_log / "sensors/cam_left/frames.csv").write_text("garbage\n")

    def change(d: dict[str, Any]) -> None:
        cam_left = d["sensors"][1]
        d["sensors"] = [
            "not an object",
            {**cam_left, "id": "Bad Id"},
            {**cam_left, "id": 7},
            {**cam_left, "type": "radar"},
            {**d["sensors"][2], "id": "cam_left"},  # a LiDAR header would be asked for
            d["sensors"][0],
        ]
        d["sensors"].insert(4, cam_left)

    edit_manifest(tiny_log, change)
    errors = _frame_errors(tiny_log)
    assert errors == ["header is 'garbage', expected t_us,image or t_us,image,mask"]


def test_a_manifest_without_a_sensor_list_checks_no_files(tiny_log: Path) -> None:
    (tiny_log / "sensors/cam_left/frames.csv").write_text("garbage\n")
    for sensors in ({"a": 1}, None, "x"):
        edit_manifest(tiny_log, lambda d, s=sensors: d.__setitem__("sensors", s))
        assert _frame_errors(tiny_log) == []
    (tiny_log / "manifest.json").write_text("[]")
    assert _frame_errors(tiny_log) == []


# --- trajectory.csv ----------------------------------------------------------------------


def _set_quaternion(root: Path, row: int, qw: float) -> None:
    lines = (root / "trajectory.csv").read_text().splitlines()
    cells = lines[row].split(",")
    cells[4:8] = [repr(qw), "0", "0", "0"]
    lines[row] = ",".join(cells)
    (root / "trajectory.csv").write_text("\n".join(lines) + "\n")


def test_quaternion_tolerance_is_exact(tiny_log: Path) -> None:
    _set_quaternion(tiny_log, 3, 1.0009)
    report = validate_log(tiny_log)
    assert report.ok and report.log is not None
    assert np.allclose(np.linalg.norm(report.log.trajectory_samples.quats_wxyz, axis=1), 1.0)
    _set_quaternion(tiny_log, 3, 0.9991)
    assert validate_log(tiny_log).ok
    _set_quaternion(tiny_log, 3, 1.0011)
    assert _errors(tiny_log) == [
        ("trajectory.csv:4", "quaternion norm is 1.0011, must be within 1e-3 of 1")
    ]
    _set_quaternion(tiny_log, 3, 0.9989)
    assert _errors(tiny_log)[0][1].startswith("quaternion norm is 0.9989")


def test_too_few_valid_poses_counts_the_valid_ones(tiny_log: Path) -> None:
    lines = (tiny_log / "trajectory.csv").read_text().splitlines()[:3]
    (tiny_log / "trajectory.csv").write_text("\n".join(lines) + "\n")
    _set_quaternion(tiny_log, 2, 2.0)
    errors = _errors(tiny_log)
    assert ("trajectory.csv", "needs at least 2 valid poses, has 1") in errors
    assert validate_log(tiny_log).log is None


# --- frames.csv --------------------------------------------------------------------------


def test_a_frames_file_with_no_rows(tiny_log: Path) -> None:
    header = (tiny_log / FRAMES).read_text().splitlines()[0]
    (tiny_log / FRAMES).write_text(header + "\n")
    assert _errors(tiny_log) == [(FRAMES, "has no frames")]


def test_has_no_frames_is_not_added_to_row_errors(tiny_log: Path) -> None:
    lines = (tiny_log / FRAMES).read_text().splitlines()
    rows = [lines[0]] + [r.split(",")[0] + ",images/missing.png" for r in lines[1:]]
    (tiny_log / FRAMES).write_text("\n".join(rows) + "\n")
    errors = _errors(tiny_log)
    assert len(errors) == 3 and all(w.startswith(f"{FRAMES}:") for w, _ in errors)
    assert errors[0][0] == f"{FRAMES}:2 (images/missing.png)"


def test_a_cloud_with_no_valid_point_names_its_file(tiny_log: Path) -> None:
    first = sorted((tiny_log / "sensors/lidar_top/points").iterdir())[0]
    np.save(first, np.zeros((5, 4), np.float32))
    ((where, message),) = _errors(tiny_log)
    assert where == f"sensors/lidar_top/frames.csv:2 (points/{first.name})"
    assert message == f"point cloud 'points/{first.name}' has no valid point"


def test_a_valid_log_names_its_frames_and_masks(tmp_path: Path) -> None:
    root = write_tiny_log(tmp_path / "log", masks=True)
    report = validate_log(root)
    assert report.ok and report.problems == []
    assert report.log is not None
    frame = report.log.frames["cam_left"][0]
    assert frame.mask is not None and frame.mask.startswith("masks/")
    assert report.log.frames["lidar_top"][0].mask is None
    assert [f.t_us for f in report.log.frames["cam_front"]] == [T0, T0 + 100_000, T0 + 200_000]


# --- coverage ----------------------------------------------------------------------------


def _end_trajectory_at(root: Path, t_us: int) -> None:
    lines = (root / "trajectory.csv").read_text().splitlines()
    kept = [lines[0]] + [r for r in lines[1:] if int(r.split(",")[0]) <= t_us]
    (root / "trajectory.csv").write_text("\n".join(kept) + "\n")


def test_the_reference_is_held_to_the_trajectory_and_others_to_the_bound(tiny_log: Path) -> None:
    """The trajectory ends on the reference's last frame: the reference keeps all of its
    frames (its offset is fixed), the others lose those their offset bound could push out."""
    _end_trajectory_at(tiny_log, T0 + 200_000)
    report = validate_log(tiny_log, time_bound_s=0.05)
    assert report.ok, [str(p) for p in report.errors]
    assert report.log is not None
    assert len(report.log.frames["cam_front"]) == 3
    assert report.log.dropped == {"cam_left": 1, "lidar_top": 1}
    assert [(p.where, p.message) for p in report.warnings] == [
        (
            label,
            "1 frames lie outside the trajectory (with the ±50 ms offset bound) and are dropped",
        )
        for label in (FRAMES, "sensors/lidar_top/frames.csv")
    ]


def test_a_sensor_left_with_no_frame_is_an_error(tiny_log: Path) -> None:
    _end_trajectory_at(tiny_log, T0 + 200_000)
    lo = T0 - 1_000_000
    assert (FRAMES, (
        f"all 3 frames lie outside the trajectory's coverage [{lo}, {T0 + 200_000}] us "
        "(with the ±500 ms offset bound)"
    )) in _errors(tiny_log)  # fmt: skip
    assert validate_log(tiny_log).log is None


# --- files no part of the log names ------------------------------------------------------


def test_unnamed_files_are_warned_about_by_path(tiny_log: Path) -> None:
    (tiny_log / "notes.txt").write_text("x")
    (tiny_log / "sensors/cam_left/images/spare.png").write_bytes(b"x")
    (tiny_log / "sensors/cam_left/calib").mkdir()
    (tiny_log / "sensors/cam_left/calib/k.txt").write_text("x")
    (tiny_log / "sensors/README").write_text("x")
    report = validate_log(tiny_log)
    assert report.ok
    unnamed = "not named by the manifest or any frames.csv; ignored"
    assert [(p.where, p.message, p.severity) for p in report.problems] == [
        ("sensors/README", "folder of no sensor in the manifest; ignored", "warning"),
        ("notes.txt", unnamed, "warning"),
        ("sensors/cam_left/calib/k.txt", unnamed, "warning"),
        ("sensors/cam_left/images/spare.png", unnamed, "warning"),
    ]


def test_the_list_of_unnamed_files_is_bounded(tiny_log: Path) -> None:
    for i in range(MAX_LISTED_EXTRAS):
        (tiny_log / f"extra{i:02d}.txt").write_text("x")
    problems = _problems(tiny_log)
    assert len(problems) == MAX_LISTED_EXTRAS and all(s == "warning" for *_, s in problems)
    (tiny_log / "extra99.txt").write_text("x")
    (tiny_log / "extra98.txt").write_text("x")
    problems = _problems(tiny_log)
    assert len(problems) == MAX_LISTED_EXTRAS + 1
    assert problems[-1] == (
        "(log)",
        "2 more files not named by the manifest or any frames.csv; ignored",
        "warning",
    )
    assert problems[0][0] == "extra00.txt" and problems[-2][0] == "extra19.txt"
