from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from soac.convert.common import ConvertError
from soac.convert.kitti360 import convert_kitti360, read_timestamps
from soac.log import read_log
from soac.log.validate import validate_log
from soac.preview import project_lidar
from tests.convert.kitti360_fixture import MARKER, SEQ, write_kitti360


def marker_pixel(log, camera: str, k: int) -> np.ndarray:
    proj = project_lidar(log, log.ground_truth(), camera, k)
    hit = np.isclose(proj.intensity, MARKER)
    assert hit.sum() == 1, "the marker point is not in view"
    return proj.uv[hit][0]


def test_converted_log_is_valid_and_the_marker_lands_on_its_pixel(tmp_path: Path) -> None:
    fx = write_kitti360(tmp_path / "kitti360")
    # The fixture's scans are taken at their stamps' poses: nothing to deskew.
    out, dropped = convert_kitti360(fx.root, SEQ, tmp_path / "log", frames=(7, 12), deskew=False)
    report = validate_log(out)
    assert report.ok, [str(p) for p in report.problems]
    log = read_log(out)
    assert [s.id for s in log.manifest.sensors] == ["image_00", "image_01", "velodyne"]
    assert len(log.frames["image_00"]) == 5  # 7..12 without the frame that has no pose
    assert ("image_01", "no pose in cam0_to_world.txt") in dropped.counts
    k = [f.t_us for f in log.frames["image_01"]].index(
        read_timestamps(fx.root / "data_2d_raw" / SEQ / "image_01" / "timestamps.txt")[
            fx.marker_frame
        ]
    )
    uv = marker_pixel(log, "image_01", k)
    assert uv == pytest.approx(fx.marker_uv, abs=1e-3)
    assert log.manifest.ground_truth["image_01"].translation[0] == pytest.approx(0.6, abs=0.05)


def test_step_and_errors(tmp_path: Path) -> None:
    fx = write_kitti360(tmp_path / "kitti360")
    out, dropped = convert_kitti360(fx.root, SEQ, tmp_path / "log", frames=(6, 13), step=2)
    assert len(read_log(out).frames["image_00"]) == 3  # 6, 8, 12: frame 10 has no pose
    assert dropped.counts[("velodyne", "no pose in cam0_to_world.txt")] == 1
    with pytest.raises(ConvertError, match="not empty"):
        convert_kitti360(fx.root, SEQ, out, frames=(6, 13))
    with pytest.raises(ConvertError, match="image_02"):
        convert_kitti360(fx.root, SEQ, tmp_path / "l2", frames=(6, 9),
                         cameras=("image_00", "image_02"))  # fmt: skip
    (fx.root / "calibration" / "calib_cam_to_velo.txt").write_text("1 2 3\n")
    with pytest.raises(ConvertError, match=r"calib_cam_to_velo\.txt"):
        convert_kitti360(fx.root, SEQ, tmp_path / "l3", frames=(6, 9))


def test_calibration_text_keys_are_skipped_by_name_and_other_text_is_an_error(
    tmp_path: Path,
) -> None:
    fx = write_kitti360(tmp_path / "kitti360")
    persp = fx.root / "calibration" / "perspective.txt"
    assert persp.read_text().startswith("calib_time: 17-Feb-2016")
    convert_kitti360(fx.root, SEQ, tmp_path / "ok", frames=(6, 9))
    lines = persp.read_text().splitlines()
    lines.insert(3, "R_rect_02: not a number")
    persp.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConvertError, match=r"perspective\.txt:4: not numbers"):
        convert_kitti360(fx.root, SEQ, tmp_path / "bad", frames=(6, 9))
