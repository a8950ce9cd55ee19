from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from soac.convert.common import ConvertError
from soac.convert.nuscenes import convert_nuscenes
from soac.log import read_log
from soac.log.validate import validate_log
from soac.preview import project_lidar
from tests.convert.nuscenes_fixture import MARKER, write_nuscenes


def test_tables_to_log_and_the_marker_lands_on_its_pixel(tmp_path: Path) -> None:
    fx = write_nuscenes(tmp_path / "nuscenes")
    out, _ = convert_nuscenes(fx.root, "scene-0061", tmp_path / "log",
                              cameras=("CAM_FRONT", "CAM_FRONT_LEFT"))  # fmt: skip
    report = validate_log(out)
    assert report.ok, [str(p) for p in report.problems]
    log = read_log(out)
    assert log.manifest.vehicle_id == "n015"
    assert [s.id for s in log.manifest.sensors] == ["cam_front", "cam_front_left", "lidar_top"]
    rows = {s: len((out / "sensors" / s / "frames.csv").read_text().splitlines()) - 1
            for s in ("cam_front", "lidar_top")}  # fmt: skip
    assert rows == {"cam_front": 19, "lidar_top": 31}  # every sweep, not just the 4 key frames
    k = [f.t_us for f in log.frames["cam_front_left"]].index(fx.marker_t_us)
    proj = project_lidar(log, log.ground_truth(), "cam_front_left", k)
    hit = np.isclose(proj.intensity, MARKER)
    assert hit.sum() == 1
    assert proj.uv[hit][0] == pytest.approx(fx.marker_uv, abs=1e-2)
    rot = log.manifest.ground_truth["cam_front_left"].rotation
    assert abs(rot[0]) < 0.95  # 55° from the front camera


def test_bad_requests_name_what_is_missing(tmp_path: Path) -> None:
    fx = write_nuscenes(tmp_path / "nuscenes")
    with pytest.raises(ConvertError, match="scene-9999"):
        convert_nuscenes(fx.root, "scene-9999", tmp_path / "a")
    with pytest.raises(ConvertError, match="CAM_BACK"):
        convert_nuscenes(fx.root, "scene-0061", tmp_path / "b", cameras=("CAM_FRONT", "CAM_BACK"))
    with pytest.raises(ConvertError, match="v9"):
        convert_nuscenes(fx.root, "scene-0061", tmp_path / "c", version="v9")


def test_lidar_odometry_trajectory_agrees_with_the_ego_poses(tmp_path: Path) -> None:
    pytest.importorskip("kiss_icp")
    fx = write_nuscenes(tmp_path / "nuscenes", static=True)
    ego, _ = convert_nuscenes(fx.root, "scene-0061", tmp_path / "ego", cameras=("CAM_FRONT",))
    odo, _ = convert_nuscenes(fx.root, "scene-0061", tmp_path / "odo", cameras=("CAM_FRONT",),
                              trajectory_source="lidar-odometry")  # fmt: skip
    a, b = read_log(ego).trajectory, read_log(odo).trajectory
    times = [f.t_us for f in read_log(odo).frames["cam_front"]]
    for t_us in times[::3]:
        Ta, Tb = a(a.time_s(t_us)), b(b.time_s(t_us))
        assert float(np.linalg.norm(Ta[:3, 3] - Tb[:3, 3])) < 0.05
    assert validate_log(odo).ok
