"""The KITTI-360 converter on the data set's own files (``../shared/data/kitti360-sample``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from soac.convert.kitti360 import convert_kitti360
from soac.log import read_log
from soac.log.poses import pose_to_matrix
from soac.log.validate import validate_log
from tests.real_data import KITTI360, KITTI360_FRAMES, KITTI360_SEQUENCE, require


def _numbers(path: Path, key: str | None = None) -> np.ndarray:
    """A matrix as the devkit reads it, independently of the converter's parser."""
    for line in path.read_text().splitlines():
        if key is None:
            return np.array(line.split(), dtype=float)
        if line.startswith(f"{key}:"):
            return np.array(line.split(":", 1)[1].split(), dtype=float)
    raise AssertionError(f"{key} not in {path}")


@pytest.fixture(scope="module")
def converted(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, list[str]]:
    root = require(KITTI360)
    out = tmp_path_factory.mktemp("k360")
    deskewed, notes = convert_kitti360(root, KITTI360_SEQUENCE, out / "log",
                                       KITTI360_FRAMES, cameras=("image_00",))  # fmt: skip
    raw, _ = convert_kitti360(root, KITTI360_SEQUENCE, out / "raw", KITTI360_FRAMES,
                              cameras=("image_00",), deskew=False)  # fmt: skip
    return deskewed, raw, notes.lines()


def test_the_real_sample_converts_validates_and_carries_the_data_sets_calibration(
    converted: tuple[Path, Path, list[str]],
) -> None:
    out, _, _ = converted
    report = validate_log(out, time_bound_s=0.0)
    assert report.ok, [str(p) for p in report.problems]
    log = report.log
    assert log is not None
    assert [s.id for s in log.manifest.sensors] == ["image_00", "velodyne"]
    assert len(log.frames["image_00"]) == len(log.frames["velodyne"]) == 25
    cam = log.camera("image_00")
    assert (cam.width, cam.height) == (1408, 376)
    assert cam.intrinsics.fx == pytest.approx(552.554261)
    assert cam.distortion is None  # data_rect images are rectified

    calib = KITTI360 / "calibration"
    R_rect = np.eye(4)
    R_rect[:3, :3] = _numbers(calib / "perspective.txt", "R_rect_00").reshape(3, 3)
    cam_to_velo = np.vstack([_numbers(calib / "calib_cam_to_velo.txt").reshape(3, 4),
                             [0, 0, 0, 1]])  # fmt: skip
    expected = R_rect @ np.linalg.inv(cam_to_velo)
    truth = pose_to_matrix(log.manifest.ground_truth["velodyne"]).numpy()
    assert truth == pytest.approx(expected, abs=1e-6)
    prior = pose_to_matrix(log.sensor("velodyne").prior).numpy()
    assert prior == pytest.approx(expected, abs=1e-6)


def test_sweeps_are_deskewed_by_default_and_kept_raw_on_request(
    converted: tuple[Path, Path, list[str]],
) -> None:
    out, raw_out, notes = converted
    assert any("deskewed" in line for line in notes)
    log, raw_log = read_log(out, time_bound_s=0.0), read_log(raw_out, time_bound_s=0.0)
    k = 12
    shipped = np.fromfile(
        KITTI360 / "data_3d_raw" / KITTI360_SEQUENCE / "velodyne_points" / "data"
        / f"{KITTI360_FRAMES[0] + k:010d}.bin", dtype="<f4",
    ).reshape(-1, 4)  # fmt: skip
    raw = raw_log.load_points("velodyne", k)
    assert np.array_equal(raw, shipped)
    fixed = log.load_points("velodyne", k)
    assert fixed.shape == raw.shape
    assert np.array_equal(fixed[:, 3], raw[:, 3])
    moved = np.linalg.norm(fixed[:, :3] - raw[:, :3], axis=1)
    az = np.abs(np.arctan2(raw[:, 1], raw[:, 0]))
    # About 10 m/s: nothing moves straight ahead (the stamp), about half a metre behind.
    assert np.median(moved[az < np.radians(5)]) < 0.02
    assert 0.35 < np.median(moved[az > np.radians(175)]) < 0.65
