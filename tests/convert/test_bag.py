from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from soac.convert.bag import convert_bag
from soac.convert.common import ConvertError
from soac.log import read_log
from soac.log.validate import validate_log
from soac.preview import project_lidar
from tests.convert.bag_fixture import MARKER, write_bag

pytest.importorskip("rosbags")


@pytest.mark.parametrize("kind", ["ros2", "ros2-mcap", "ros1", "ros1-mcap"])
def test_bag_to_log_and_the_marker_lands_on_its_pixel(tmp_path: Path, kind: str) -> None:
    bag = tmp_path / {"ros1": "rec.bag", "ros1-mcap": "rec.mcap"}.get(kind, "rec")
    fx = write_bag(bag, kind)
    out, dropped = convert_bag(
        fx.path, tmp_path / "log", "/cam_front/image_raw",
        cameras=("/cam_left/image_raw/compressed",), lidars=("/lidar/points",),
        odometry="/odom",
    )  # fmt: skip
    report = validate_log(out)
    assert report.ok, [str(p) for p in report.problems]
    log = read_log(out)
    assert [s.id for s in log.manifest.sensors] == ["cam_front", "cam_left", "lidar"]
    left = log.camera("cam_left")
    assert left.distortion is not None and left.distortion.coeffs[0] == pytest.approx(0.01)
    assert log.camera("cam_front").distortion is None
    k = [f.t_us for f in log.frames["cam_left"]].index(fx.marker_t_us)
    proj = project_lidar(log, log.ground_truth(), "cam_left", k)
    hit = np.isclose(proj.intensity, MARKER)
    assert hit.sum() == 1
    assert proj.uv[hit][0] == pytest.approx(fx.marker_uv, abs=1e-2)
    # The images survive the trip: bgr8 is turned into RGB, PNG is decoded.
    assert log.load_image("cam_front", 0).shape == (40, 64, 3)
    assert not dropped.counts


def test_missing_topics_are_named(tmp_path: Path) -> None:
    fx = write_bag(tmp_path / "rec", "ros2")
    with pytest.raises(ConvertError, match="/nope/image_raw"):
        convert_bag(fx.path, tmp_path / "a", "/nope/image_raw", odometry="/odom")
    with pytest.raises(ConvertError, match="/odom2"):
        convert_bag(fx.path, tmp_path / "b", "/cam_front/image_raw", odometry="/odom2")
    with pytest.raises(ConvertError, match="world-frame"):
        convert_bag(fx.path, tmp_path / "c", "/cam_front/image_raw")
