"""Logs at the edges of what calibration accepts: frames on the trajectory's ends, time
offsets the run keeps or learns, and a log with nothing to calibrate."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from soac.calib.trainer import NothingToCalibrateError
from soac.log import LogWriter, Manifest, TrajectorySamples, read_log
from soac.pipeline import calibrate
from tests.calib.conftest import tiny_config
from tests.helpers import T0, H, W, manifest_dict


def _log_on_its_samples(root: Path, sensors: tuple[str, ...], frames: int = 12) -> Path:
    """Every frame stamped on a trajectory sample, the first and the last included, as in a
    data set whose poses are given per camera frame (KITTI-360's cam0_to_world)."""
    data = manifest_dict()
    data["sensors"] = [s for s in data["sensors"] if s["id"] in sensors]
    for s in data["sensors"]:
        s["prior"]["time_offset_s"] = 0.0
    data["ground_truth"] = {
        k: {**v, "time_offset_s": 0.0} for k, v in data["ground_truth"].items() if k in sensors
    }
    writer = LogWriter(root, Manifest.model_validate(data))
    t_us = T0 + np.arange(frames, dtype=np.int64) * 100_000
    yaw = np.linspace(0, 0.3, frames)
    xyz = np.stack([np.arange(frames) * 1.0, np.zeros(frames), np.zeros(frames)], axis=1)
    q = np.stack([np.cos(yaw / 2), 0 * yaw, -np.sin(yaw / 2), 0 * yaw], axis=1)
    writer.set_trajectory(TrajectorySamples(t_us, xyz, q))
    rng = np.random.default_rng(0)
    for t in t_us:
        for s in data["sensors"]:
            if s["type"] == "camera":
                writer.add_camera_frame(s["id"], int(t), rng.integers(0, 256, (H, W, 3), np.uint8))
            else:
                writer.add_lidar_frame(s["id"], int(t), rng.normal(0, 5, (200, 4)).astype("f4"))
    return writer.close()


def test_frames_on_the_trajectorys_first_and_last_sample_are_calibrated(tmp_path: Path) -> None:
    log = read_log(_log_on_its_samples(tmp_path / "log", ("cam_front", "lidar_top")),
                   time_bound_s=0.0)  # fmt: skip
    assert len(log.frames["lidar_top"]) == 12
    result = calibrate(log, tiny_config(learn_time=False, quality=False))
    assert set(result.sensors) == {"cam_front", "lidar_top"}
    assert result.sensors["lidar_top"].time_offset_s == 0.0


def test_a_learned_offset_drops_the_frames_its_reach_leaves_and_counts_them(
    tmp_path: Path,
) -> None:
    log = read_log(_log_on_its_samples(tmp_path / "log", ("cam_front", "lidar_top")),
                   time_bound_s=0.0)  # fmt: skip
    kept = log.covered({"lidar_top": 0.0}, {"lidar_top": 0.3})
    assert len(kept.frames["lidar_top"]) == 12 - 2 * 3  # 3 frames within 0.3 s of each end
    assert kept.dropped["lidar_top"] == 6
    assert len(kept.frames["cam_front"]) == 12
    with pytest.raises(ValueError, match="'lidar_top': none of its 12 frames"):
        log.covered({"lidar_top": 0.0}, {"lidar_top": 0.6})
    # A run that learns the offset over a reach longer than the drive has nothing to place.
    with pytest.raises(ValueError, match="'lidar_top': none of its 12 frames"):
        calibrate(log, tiny_config(time_bound_s=0.6, unobservable_time="learn", quality=False))


def test_a_log_with_only_its_reference_camera_gets_a_clear_error(tmp_path: Path) -> None:
    log = read_log(_log_on_its_samples(tmp_path / "log", ("cam_front",)), time_bound_s=0.0)
    with pytest.raises(NothingToCalibrateError, match="only its reference camera 'cam_front'"):
        calibrate(log, tiny_config(quality=False))


def test_a_perturbed_copy_keeps_the_frames_near_the_trajectorys_ends(tmp_path: Path) -> None:
    from soac.cli.main import main

    src = _log_on_its_samples(tmp_path / "log", ("cam_front", "lidar_top"))
    out = tmp_path / "perturbed"
    args = ["perturb", str(src), "--rotation-deg", "1", "--time-ms", "0", "--out", str(out)]
    assert main(args) == 0
    assert len(read_log(out, time_bound_s=0.0).frames["lidar_top"]) == 12
