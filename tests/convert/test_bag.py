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


def _marker_uv(out: Path, fx: object) -> np.ndarray:
    log = read_log(out)
    k = [f.t_us for f in log.frames["cam_left"]].index(fx.marker_t_us)  # type: ignore[attr-defined]
    proj = project_lidar(log, log.ground_truth(), "cam_left", k)
    hit = np.isclose(proj.intensity, MARKER)
    assert hit.sum() == 1
    return proj.uv[hit][0]


def test_clouds_with_point_times_are_deskewed_to_their_stamps(tmp_path: Path) -> None:
    """A raw sweep: every point fired within 50 ms of the stamp, with Velodyne's ``time``."""
    fx = write_bag(tmp_path / "rec", "ros2", point_times=True)
    common = ("/cam_front/image_raw",)
    kw = {"cameras": ("/cam_left/image_raw/compressed",), "lidars": ("/lidar/points",),
          "odometry": "/odom"}  # fmt: skip
    out, dropped = convert_bag(fx.path, tmp_path / "log", *common, **kw)  # type: ignore[arg-type]
    assert any("deskewed to their stamps by per-point time" in n for n in dropped.lines())
    assert _marker_uv(out, fx) == pytest.approx(fx.marker_uv, abs=1e-2)
    # Kept raw, the marker is where the LiDAR saw it 40 ms earlier: pixels off.
    raw, kept = convert_bag(fx.path, tmp_path / "raw", *common, **kw, deskew=False)  # type: ignore[arg-type]
    assert any("--no-deskew" in n for n in kept.lines())
    assert np.abs(_marker_uv(raw, fx) - np.asarray(fx.marker_uv)).max() > 1.0


def test_point_times_by_driver_convention() -> None:
    from types import SimpleNamespace as Msg

    from soac.convert.bag import point_times

    stamp_us = 1_700_000_000_000_000
    xyz = np.array([[1.0, 2.0, 3.0], [np.nan, 0.0, 0.0], [4.0, 5.0, 6.0]])

    def cloud(datatype: int, fmt: str, values: list[float], name: str = "time") -> Msg:
        dt = np.dtype({"names": ["x", "y", "z", "tt"], "formats": ["<f4", "<f4", "<f4", fmt],
                       "offsets": [0, 4, 8, 12], "itemsize": 24})  # fmt: skip
        rec = np.zeros(3, dt)
        rec["x"], rec["y"], rec["z"], rec["tt"] = *xyz.T, values
        fields = [Msg(name=c, offset=4 * i, datatype=7) for i, c in enumerate("xyz")]
        fields.append(Msg(name=name, offset=12, datatype=datatype))
        return Msg(fields=fields, is_bigendian=False, point_step=24, row_step=72, width=3,
                   height=1, data=rec.tobytes())  # fmt: skip

    # Velodyne: float32 seconds from the stamp; the NaN point is dropped as decode_points does.
    got = point_times(cloud(7, "<f4", [-0.05, 0.0, 0.02]), stamp_us, "/v")
    assert got == pytest.approx([-0.05, 0.02], abs=1e-7)
    # Ouster: uint32 nanoseconds.
    got = point_times(cloud(6, "<u4", [0, 0, 30_000_000], name="t"), stamp_us, "/o")
    assert got == pytest.approx([0.0, 0.03])
    # Hesai: float64 Unix seconds.
    absolute = [stamp_us * 1e-6 - 0.01, 0.0, stamp_us * 1e-6 + 0.04]
    got = point_times(cloud(8, "<f8", absolute, name="timestamp"), stamp_us, "/h")
    assert got == pytest.approx([-0.01, 0.04], abs=1e-6)
    # No such field: nothing to deskew with.
    plain = cloud(7, "<f4", [0, 0, 0], name="ring")
    assert point_times(plain, stamp_us, "/p") is None
    # Times that are not one sweep's are refused, not applied.
    with pytest.raises(ConvertError, match="not one sweep"):
        point_times(cloud(7, "<f4", [0.0, 0.0, 5.0]), stamp_us, "/v")
