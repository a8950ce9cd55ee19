"""What the writer writes, the reader reads back unchanged."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from soac.log import Manifest, copy_log, read_log
from soac.log.writer import manifest_json
from tests.helpers import manifest_dict, write_tiny_log


def test_manifest_json_matches_spec_shape() -> None:
    m = Manifest.model_validate(manifest_dict())
    data = manifest_json(m)
    assert data["sensors"][0]["distortion"] is None
    assert data["sensors"][1]["distortion"]["model"] == "opencv"
    assert "ground_truth" in data
    m2 = m.model_copy(update={"vehicle_id": None, "ground_truth": None})
    data2 = manifest_json(m2)
    assert "vehicle_id" not in data2 and "ground_truth" not in data2
    assert Manifest.model_validate(json.loads(json.dumps(data))) == m


def test_round_trip_copy(tmp_path: Path) -> None:
    src = read_log(write_tiny_log(tmp_path / "a", frames=4, masks=True))
    copy_log(src, tmp_path / "b")
    dst = read_log(tmp_path / "b")
    assert dst.manifest == src.manifest
    assert dst.frames == src.frames
    for field in ("t_us", "translations", "quats_wxyz"):
        np.testing.assert_array_equal(
            getattr(dst.trajectory_samples, field), getattr(src.trajectory_samples, field)
        )
    for k in range(4):
        np.testing.assert_array_equal(dst.load_image("cam_left", k), src.load_image("cam_left", k))
        np.testing.assert_array_equal(dst.load_mask("cam_left", k), src.load_mask("cam_left", k))
        np.testing.assert_array_equal(
            dst.load_points("lidar_top", k), src.load_points("lidar_top", k)
        )


def test_copy_refuses_non_empty_target(tmp_path: Path) -> None:
    src = read_log(write_tiny_log(tmp_path / "a"))
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "x").write_text("x")
    with pytest.raises(FileExistsError):
        copy_log(src, tmp_path / "b")


def test_priors_and_ground_truth(tiny_log: Path) -> None:
    log = read_log(tiny_log)
    assert log.priors()["cam_front"].is_identity()
    gt = log.ground_truth()
    assert gt is not None
    assert gt["cam_front"].is_identity()
    assert gt["lidar_top"].time_offset_s == pytest.approx(-0.018)


def test_trajectory_of_log(tiny_log: Path) -> None:
    log = read_log(tiny_log)
    traj = log.trajectory
    t = traj.time_s(log.frames["cam_front"][1].t_us)
    T = traj(t)
    # The tiny trajectory moves 0.5 m per 50 ms sample along x, starting 1 s before T0.
    assert float(T[0, 3]) == pytest.approx(0.5 * (1.0 + 0.1) / 0.05)
