from __future__ import annotations

import pytest

from soac.calib.config import CalibConfig, make_config
from soac.log import DriveLog
from soac.synth import SynthConfig
from tests.helpers import perturbed_synthetic_log


@pytest.fixture(scope="session")
def small_log(tmp_path_factory: pytest.TempPathFactory) -> DriveLog:
    """3 cameras + LiDAR, 6 frames of 64x40, priors perturbed by the paper's protocol."""
    root = tmp_path_factory.mktemp("calib")
    cfg = SynthConfig(cameras=3, lidar=True, frames=6, width=64, height=40, supersample=1, seed=2)
    return perturbed_synthetic_log(root, cfg)


#: Overrides of the ``paper`` preset that make an epoch take well under a second (JSON-able,
#: so that the service tests can send them in a job request).
TINY_OVERRIDES: dict[str, object] = {
    "epochs": 2,
    "steps_per_epoch": 3,
    "patch_size": 4,
    "patches_per_camera": 4,
    "lidar_rays": 64,
    "resolutions": [16, 32],
    "features": 4,
    "hidden": 16,
    "proposal_resolutions": [[8, 16]],
    "proposal_samples": [16],
    "fine_samples": 8,
    "visibility_resolution": 8,
    "warmup_epochs": 0,
    "lidar_delay_fraction": 0.0,
    # The service tests send these on top of the cpu preset: no basin hop in a 2-epoch job.
    "hop_fraction": None,
    # Nor restarts in the assessment: tests/trust/test_restarts.py asks for them.
    "quality_restart_distances_m": (),
    # The presets' probes are ten times larger; these tests check what the assessment
    # does, not how narrow its spread gets, and would pay for them on every tiny run.
    "quality_patches": 96,
    "quality_lidar_rays": 2048,
    # Nor a polish: tests/calib/test_frozen_registration.py asks for it.
    "polish_steps": 0,
}


def tiny_config(**overrides: object) -> CalibConfig:
    """A configuration that runs in well under a second per epoch."""
    return make_config("paper", {**TINY_OVERRIDES, "device": "cpu", **overrides})
