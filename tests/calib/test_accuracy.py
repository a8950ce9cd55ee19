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


@pytest.mark.slow
def test_soac_cuts_camera_rotation_error(street: DriveLog) -> None:
    # Six epochs end at 0.20 and 0.08 of the prior's rotation error on one torch thread
    # and on two (2026-12-21); eight at 0.14-0.18 and 0.05-0.09, at a third more time,
    # five at 0.34.
    cfg = tiny_config(
        **CAMERA_RUN,
        epochs=6,
        resolutions=(32, 64, 128),
        lr_calib_start=4e-3,
        lr_calib_end=1e-3,
        warmup_epochs=1,
    )
    before, after = errors_before_and_after(street, cfg)
    for sid in ("cam_front_left", "cam_front_right"):
        assert after[sid].rotation_deg < before[sid].rotation_deg / 3, (sid, after[sid])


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
    # The front-right camera converges last: 52.0 cm to 17.6 cm on one torch thread
    # (2026-12-21), just over a third of the prior's error, which passed on two threads
    # only; eight epochs leave it at 26-27 cm on either. The front-left ends at 7 cm.
    before, after = errors_before_and_after(known_time_street, cfg)
    for sid in ("cam_front_left", "cam_front_right"):
        assert after[sid].translation_cm < before[sid].translation_cm / 2, (sid, after[sid])
        assert after[sid].rotation_deg < before[sid].rotation_deg / 3, (sid, after[sid])
        assert after[sid].time_ms < 1e-6, (sid, after[sid])


@pytest.fixture(scope="module")
def lidar_street(tmp_path_factory: pytest.TempPathFactory) -> DriveLog:
    root = tmp_path_factory.mktemp("acc-lidar")
    cfg = SynthConfig(cameras=1, lidar=True, frames=20, width=64, height=40, supersample=1, seed=1)
    return perturbed_synthetic_log(root, cfg, (2.0, 0.3, 30.0))


@pytest.mark.slow
def test_scan_consistency_cuts_the_lidars_horizontal_and_time_error(
    lidar_street: DriveLog,
) -> None:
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
    )
    result = calibrate(lidar_street, cfg)
    _, gt = calibration_from("ground-truth", lidar_street)
    _, prior = calibration_from("prior", lidar_street)
    est = {k: r.pose() for k, r in result.sensors.items()}
    before = calibration_errors(prior, gt, lidar_street.reference)["lidar_top"]
    after = calibration_errors(est, gt, lidar_street.reference)["lidar_top"]
    assert after.rotation_deg < before.rotation_deg / 3, after
    assert after.time_ms < before.time_ms / 3, after
    # Height is the NeRFs' to fix (the scans cannot see it on a flat road); across and
    # along the street (the reference camera's x and z) the scans fix it.
    horizontal = [
        abs(est["lidar_top"].translation[i] - gt["lidar_top"].translation[i]) for i in (0, 2)
    ]
    initial = [
        abs(prior["lidar_top"].translation[i] - gt["lidar_top"].translation[i]) for i in (0, 2)
    ]
    assert sum(horizontal) < sum(initial) / 3, (horizontal, initial)
