"""What a run takes from the log: the image downscale from the reference's focal length."""

from __future__ import annotations

from pathlib import Path

import pytest

from soac.calib.budget import image_downscale
from soac.calib.config import make_config
from soac.log import read_log
from tests.helpers import edit_manifest, write_tiny_log


@pytest.mark.parametrize(
    ("fx", "expected"),
    [
        (30.0, 1),  # the tiny test logs: already coarser than the preset's angle per pixel
        (190.68, 2),  # the bench log, 320 px at 80°: the factor its figures were measured at
        (552.55, 6),  # KITTI-360's rectified cameras
        (1266.4, 13),  # nuScenes' front camera
    ],
)
def test_the_cpu_preset_brings_every_log_to_one_angle_per_pixel(
    tmp_path: Path, fx: float, expected: int
) -> None:
    root = write_tiny_log(tmp_path / "log")

    def focal(m: dict) -> None:
        m["sensors"][0]["intrinsics"].update(fx=fx, fy=fx)

    edit_manifest(root, focal)
    log = read_log(root, time_bound_s=0.0)
    cfg = make_config("cpu")
    assert image_downscale(cfg, log) == expected
    assert fx / expected <= cfg.focal_px < fx / max(expected - 1, 1e-9)
    # A factor given in the config wins over the log's.
    assert image_downscale(make_config("cpu", {"downscale": 3}), log) == 3
