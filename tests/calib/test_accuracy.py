"""Calibration from the paper's perturbed prior moves towards the truth."""

from __future__ import annotations

import pytest

from soac.calib import calibrate
from soac.calibration import calibration_from
from soac.evaluate import calibration_errors
from soac.log import DriveLog, copy_log, read_log
from soac.perturb import perturb_manifest
from soac.synth import SynthConfig, generate
from tests.calib.conftest import tiny_config


@pytest.fixture(scope="module")
def street(tmp_path_factory: pytest.TempPathFactory) -> DriveLog:
    root = tmp_path_factory.mktemp("acc")
    cfg = SynthConfig(cameras=3, lidar=False, frames=12, width=96, height=64, seed=1)
    clean = read_log(generate(root / "clean", cfg).root)
    manifest = perturb_manifest(clean.manifest, 5.0, 0.5, 100.0, seed=0)
    return read_log(copy_log(clean, root / "perturbed", manifest))


@pytest.mark.slow
def test_soac_cuts_camera_rotation_error(street: DriveLog) -> None:
    cfg = tiny_config(
        epochs=8,
        steps_per_epoch=50,
        patches_per_camera=32,
        resolutions=(32, 64, 128),
        features=8,
        hidden=32,
        proposal_resolutions=((32, 64), (64, 128)),
        proposal_samples=(48, 24),
        fine_samples=16,
        visibility_resolution=32,
        lr_field=3e-2,
        lr_calib_start=4e-3,
        lr_calib_end=1e-3,
        warmup_epochs=1,
        proposal_warmup_steps=50,
    )
    result = calibrate(street, cfg)
    _, gt = calibration_from("ground-truth", street)
    _, prior = calibration_from("prior", street)
    before = calibration_errors(prior, gt, street.reference)
    after = calibration_errors(
        {k: r.pose() for k, r in result.sensors.items()}, gt, street.reference
    )
    for sid in ("cam_front_left", "cam_front_right"):
        assert after[sid].rotation_deg < before[sid].rotation_deg / 3, (sid, after[sid])
