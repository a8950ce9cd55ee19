from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from soac.convert.bag import convert_bag
from soac.convert.common import ConvertError
from soac.log import read_log
from soac.log.validate import validate_log
from soac.preview import project_lidar
from tests.convert.bag_fixture import LEFT_DISTORTION, MARKER, write_bag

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
    assert left.distortion is not None and left.distortion.coeffs == pytest.approx(
        list(LEFT_DISTORTION)
    )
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


def test_trajectory_from_tf_matches_odometry(tmp_path: Path) -> None:
    fx = write_bag(tmp_path / "rec", "ros2")
    common = ("/cam_front/image_raw",)
    a, _ = convert_bag(fx.path, tmp_path / "a", *common, odometry="/odom")
    b, _ = convert_bag(fx.path, tmp_path / "b", *common, world_frame="odom",
                       base_frame="base_link")  # fmt: skip
    ta, tb = read_log(a).trajectory_samples, read_log(b).trajectory_samples
    assert np.array_equal(ta.t_us, tb.t_us)
    assert np.allclose(ta.translations, tb.translations, atol=1e-9)
    with pytest.raises(ConvertError, match="no /tf"):
        convert_bag(fx.path, tmp_path / "c", *common, world_frame="map", base_frame="base_link")


def test_point_cloud_fields_offsets_and_endianness() -> None:
    from types import SimpleNamespace as Msg

    from soac.convert.bag import decode_points

    pts = np.array([[1.0, 2.0, 3.0, 0.5], [-4.0, 5.5, 6.0, 0.25]])
    for big in (False, True):
        o = ">" if big else "<"
        dt = np.dtype({"names": ["intensity", "x", "y", "z"],
                       "formats": [o + "u2", o + "f8", o + "f8", o + "f4"],
                       "offsets": [0, 4, 12, 20], "itemsize": 28})  # fmt: skip
        rec = np.zeros(2, dt)
        rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
        rec["intensity"] = [500, 250]
        fields = [Msg(name="intensity", offset=0, datatype=4),
                  Msg(name="x", offset=4, datatype=8),
                  Msg(name="y", offset=12, datatype=8),
                  Msg(name="z", offset=20, datatype=7)]  # fmt: skip
        msg = Msg(fields=fields, is_bigendian=big, point_step=28, row_step=56, width=2, height=1,
                 data=rec.tobytes())  # fmt: skip
        got = decode_points(msg, "/cloud")
        assert np.allclose(got[:, :3], pts[:, :3])
        assert got[:, 3].tolist() == [500.0, 250.0]
    with pytest.raises(ConvertError, match="no field"):
        decode_points(Msg(fields=fields[:2], is_bigendian=False, point_step=28, row_step=56,
                         width=2, height=1, data=b"\0" * 56), "/cloud")  # fmt: skip
