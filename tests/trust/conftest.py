from __future__ import annotations

import pytest

from soac.log import DriveLog
from soac.synth import SynthConfig
from tests.helpers import perturbed_synthetic_log


def _log(tmp_path_factory: pytest.TempPathFactory, motion: str) -> DriveLog:
    root = tmp_path_factory.mktemp(f"trust-{motion}")
    cfg = SynthConfig(frames=6, width=64, height=40, supersample=1, seed=3, motion=motion)
    return perturbed_synthetic_log(root, cfg, seed=1)


@pytest.fixture(scope="session")
def curve_log(tmp_path_factory: pytest.TempPathFactory) -> DriveLog:
    """3 cameras + LiDAR on a weaving drive with speed changes, priors perturbed."""
    return _log(tmp_path_factory, "curve")


@pytest.fixture(scope="session")
def straight_log(tmp_path_factory: pytest.TempPathFactory) -> DriveLog:
    """The same rig on a straight line at constant speed, priors perturbed."""
    return _log(tmp_path_factory, "straight")
