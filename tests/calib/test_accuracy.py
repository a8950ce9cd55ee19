"""Calibration from the paper's perturbed prior moves towards the truth."""

from __future__ import annotations

import pytest

from soac.calib.config import CalibConfig
from soac.calibration import calibration_from
from soac.evaluate import SensorError, calibration_errors
from soac.log import DriveLog
from soac.pipeline import calibrate
from soac.synth import SynthConfig
from tests.calib.conftest import tiny_config
from tests.helpers import perturbed_synthetic_log


@pytest.fixture(scope="module")
def street(tmp_path_factory: pytest.TempPathFactory) -> DriveLog:
    root = tmp_path_factory.mktemp("acc")
    cfg = SynthConfig(cameras=3, lidar=False, frames=12, width=96, height=64, seed=1)
    return perturbed_synthetic_log(root, cfg)


#: Fields and schedule that let the cameras register on these small logs.
CAMERA_RUN: dict[str, object] = {
    "steps_per_epoch": 50,
    "patches_per_camera": 32,
    "features": 8,
    "hidden": 32,
    "proposal_resolutions": ((32, 64), (64, 128)),
    "proposal_samples": (48, 24),
    "fine_samples": 16,
    "visibility_resolution": 32,
    "lr_field": 3e-2,
    "proposal_warmup_steps": 50,
}


def errors_before_and_after(
    log: DriveLog, cfg: CalibConfig
) -> tuple[dict[str, SensorError], dict[str, SensorError]]:
    """Each sensor's error at the log's prior and after calibrating it with ``cfg``."""
    result = calibrate(log, cfg)
    _, gt = calibration_from("ground-truth", log)
    _, prior = calibration_from("prior", log)
    before = calibration_errors(prior, gt, log.reference)
    after = calibration_errors({k: r.pose() for k, r in result.sensors.items()}, gt, log.reference)
    return before, after


#: Each bound is the error measured on one torch thread (as the suite runs) times 1.5
#: (benchmarks/results/2026-12-22-accuracy-test-bounds/). A regression past the margin fails.
MARGIN = 1.5


@pytest.mark.slow
def test_soac_cuts_camera_rotation_error(street: DriveLog) -> None:
    # Measured from 8.53° / 86.6 cm / 100 ms: front-left 1.713°, front-right 0.697°. On 12
    # frames of 96x64 translation and time are not told apart (85.4 and 81.8 cm, 114 and
    # 120 ms): they are held to not running away, under the correction bounds.
    cfg = tiny_config(
        **CAMERA_RUN,
        epochs=6,
        resolutions=(32, 64, 128),
        lr_calib_start=4e-3,
        lr_calib_end=1e-3,
        warmup_epochs=1,
    )
    before, after = errors_before_and_after(street, cfg)
    measured = {"cam_front_left": 1.713, "cam_front_right": 0.697}
    for sid, deg in measured.items():
        assert before[sid].rotation_deg > 8.5, before[sid]
        assert after[sid].rotation_deg < deg * MARGIN, (sid, after[sid])
        assert after[sid].translation_cm < 95.0 and after[sid].time_ms < 130.0, (sid, after[sid])


@pytest.fixture(scope="module")
def known_time_street(tmp_path_factory: pytest.TempPathFactory) -> DriveLog:
    root = tmp_path_factory.mktemp("acc-translation")
    cfg = SynthConfig(cameras=3, lidar=False, frames=20, width=128, height=80, seed=1)
    return perturbed_synthetic_log(root, cfg, (1.0, 0.3, 0.0))


@pytest.mark.slow
def test_soac_cuts_camera_translation_error_where_the_time_offsets_are_known(
    known_time_street: DriveLog,
) -> None:
    # On the rotation test's 12 frames of 96x64 the cameras' translation hardly moved
    # (87 to 78 cm with the protocol's prior; 52 to 43 cm with 0.3 m and time known):
    # the parallax that separates translation from rotation is a pixel or two there.
    # With a time error as well, 20 frames of 128x80 still left 42-66 cm: time and
    # translation trade on so short a drive (the bench's 40 frames tell them apart).
    cfg = tiny_config(
        **CAMERA_RUN,
        epochs=10,
        resolutions=(32, 64, 128, 256),
        box_margin_m=(15.0, 15.0, 8.0),
        lr_calib_start=8e-3,
        lr_calib_end=8e-4,
        lr_translation_scale=3.0,
        learn_time=False,
        warmup_epochs=2,
    )
    # Measured from 1.73° / 52.0 cm: front-left 0.302° / 7.28 cm, front-right 0.292° /
    # 17.62 cm (it converges last). Time is neither perturbed nor learned here.
    before, after = errors_before_and_after(known_time_street, cfg)
    measured = {"cam_front_left": (0.302, 7.28), "cam_front_right": (0.292, 17.62)}
    for sid, (deg, cm) in measured.items():
        assert before[sid].translation_cm > 50.0, before[sid]
        assert after[sid].translation_cm < cm * MARGIN, (sid, after[sid])
        assert after[sid].rotation_deg < deg * MARGIN, (sid, after[sid])


@pytest.fixture(scope="module")
def lidar_street(tmp_path_factory: pytest.TempPathFactory) -> DriveLog:
    root = tmp_path_factory.mktemp("acc-lidar")
    cfg = SynthConfig(cameras=1, lidar=True, frames=20, width=64, height=40, supersample=1, seed=1)
    return perturbed_synthetic_log(root, cfg, (2.0, 0.3, 30.0))


def _lidar_run(log: DriveLog, method: str) -> tuple[SensorError, list[float], list[float]]:
    """The LiDAR's error after a short run, and its translation error per axis (cm, the
    reference camera's x, y, z) after and at the prior."""
    cfg = tiny_config(
        epochs=6,
        steps_per_epoch=40,
        lidar_rays=256,
        lidar_teaches=False,
        lidar_registration_loss="surface",
        lidar_seen_only=True,
        w_lidar_scan=10.0,
        lidar_scan_gap_frames=10,
        lr_calib_start=8e-3,
        lr_calib_end=4e-3,
        lr_translation_scale=3.0,
        quality=False,
        method=method,
    )
    result = calibrate(log, cfg)
    _, gt = calibration_from("ground-truth", log)
    _, prior = calibration_from("prior", log)
    est = {k: r.pose() for k, r in result.sensors.items()}
    after = calibration_errors(est, gt, log.reference)["lidar_top"]
    g = gt["lidar_top"].translation
    axes = [100 * (est["lidar_top"].translation[i] - g[i]) for i in range(3)]
    initial = [100 * (prior["lidar_top"].translation[i] - g[i]) for i in range(3)]
    return after, axes, initial


@pytest.mark.slow
def test_scan_consistency_cuts_the_lidars_horizontal_and_time_error(
    lidar_street: DriveLog,
) -> None:
    # Measured from 3.44° / 30 cm per axis / 30 ms: 0.051°, x +8.37 cm, z -6.99 cm, 0.56 ms.
    # Height (y) is the NeRFs' to fix, as the scans cannot see it on a flat road, and one
    # 64x40 camera's NeRF does not: it ended at -53 cm, so it is not asserted here.
    after, axes, initial = _lidar_run(lidar_street, "soac")
    assert initial == pytest.approx([-30.0, -30.0, -30.0], abs=0.01)
    assert after.rotation_deg < 0.051 * MARGIN, after
    assert after.time_ms < 0.56 * MARGIN, after
    assert abs(axes[0]) < 8.37 * MARGIN and abs(axes[2]) < 6.99 * MARGIN, axes


@pytest.mark.slow
def test_moisst_calibrates_the_lidar_height_included(lidar_street: DriveLog) -> None:
    # MOISST's one NeRF learns from the LiDAR too, which places its height. Measured from
    # the same prior: 0.083°, x +6.91, y +5.10, z -6.71 cm, 0.66 ms.
    after, axes, _ = _lidar_run(lidar_street, "moisst")
    assert after.rotation_deg < 0.083 * MARGIN, after
    assert after.time_ms < 0.66 * MARGIN, after
    for axis, cm in zip(axes, (6.91, 5.10, 6.71), strict=True):
        assert abs(axis) < cm * MARGIN, axes
