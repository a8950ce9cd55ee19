"""Every bad row is reported, not only the first; the fewest poses a trajectory may have;
a sensor folder that is not a folder does not hide the others' unnamed files."""

from __future__ import annotations

import shutil
from pathlib import Path

from soac.log import validate_log


def _rows(root: Path) -> list[str]:
    return (root / "trajectory.csv").read_text().splitlines()


def _write_rows(root: Path, lines: list[str]) -> None:
    (root / "trajectory.csv").write_text("\n".join(lines) + "\n")


def test_every_bad_trajectory_row_is_reported(tiny_log: Path) -> None:
    lines = _rows(tiny_log)
    for row in (3, 5):  # a cell that is no number
        cells = lines[row].split(",")
        cells[1] = "east"
        lines[row] = ",".join(cells)
    for row in (7, 9):  # a quaternion far from unit norm
        cells = lines[row].split(",")
        cells[4:8] = ["2", "0", "0", "0"]
        lines[row] = ",".join(cells)
    _write_rows(tiny_log, lines)
    where = [p.where for p in validate_log(tiny_log).errors]
    assert where == [f"trajectory.csv:{n + 1}" for n in (3, 5, 7, 9)], where


def test_two_poses_are_enough(tiny_log: Path) -> None:
    lines = _rows(tiny_log)
    _write_rows(tiny_log, [lines[0], lines[1], lines[-1]])
    report = validate_log(tiny_log)
    assert report.ok, [str(p) for p in report.errors]
    assert report.log is not None and len(report.log.trajectory_samples.t_us) == 2


def test_a_sensor_folder_that_is_a_file_hides_no_other_sensors_files(tiny_log: Path) -> None:
    shutil.rmtree(tiny_log / "sensors" / "cam_front")
    (tiny_log / "sensors" / "cam_front").write_text("not a folder")
    (tiny_log / "sensors" / "cam_left" / "images" / "spare.png").write_bytes(b"x")
    report = validate_log(tiny_log)
    assert any(p.where == "sensors/cam_front/frames.csv" for p in report.errors)
    assert [p.where for p in report.warnings] == ["sensors/cam_left/images/spare.png"]


def test_the_offset_bound_is_given_in_milliseconds(tiny_log: Path) -> None:
    """A 1.2 s bound on the tiny log's 2.95 s trajectory: cam_left keeps one frame of three
    (a warning), lidar_top none (an error); both name the bound."""
    report = validate_log(tiny_log, time_bound_s=1.2)
    assert [(p.severity, p.where) for p in report.problems] == [
        ("warning", "sensors/cam_left/frames.csv"),
        ("error", "sensors/lidar_top/frames.csv"),
    ]
    assert all("(with the ±1200 ms offset bound)" in p.message for p in report.problems)
