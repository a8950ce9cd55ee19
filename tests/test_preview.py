from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from soac.calibration import calibration_from
from soac.log import read_log
from soac.preview import project_lidar, render_preview
from soac.synth import SynthConfig, generate


@pytest.fixture(scope="module")
def synth_log(tmp_path_factory: pytest.TempPathFactory):
    cfg = SynthConfig(cameras=3, frames=3, width=96, height=64, supersample=1, seed=1)
    return read_log(generate(tmp_path_factory.mktemp("p") / "log", cfg).root)


def test_before_after_panel_png(synth_log, tmp_path: Path) -> None:
    panels = [calibration_from("prior", synth_log), calibration_from("ground-truth", synth_log)]
    out = tmp_path / "p.png"
    data = render_preview(synth_log, "cam_front_left", panels, frame=1, out=out)
    assert out.read_bytes() == data
    im = Image.open(io.BytesIO(data))
    assert im.format == "PNG"
    w, h = im.size
    assert w >= 600 and h > 2 * 64 * (600 / 96) * 0.9
    # The panel shows coloured points: many pixels differ from plain greys.
    arr = np.asarray(im.convert("RGB")).astype(int)
    saturated = (arr.max(axis=2) - arr.min(axis=2)) > 80
    assert saturated.mean() > 0.01


def test_projection_under_ground_truth_fills_the_image(synth_log) -> None:
    _, gt = calibration_from("ground-truth", synth_log)
    proj = project_lidar(synth_log, gt, "cam_front", 1)
    assert proj.uv.shape[0] > 500
    assert (proj.depth > 0).all()
    assert proj.uv[:, 0].min() >= -0.5 and proj.uv[:, 0].max() < 96 - 0.5


def test_bad_frame_and_no_lidar(synth_log, tmp_path: Path) -> None:
    panels = [calibration_from("ground-truth", synth_log)]
    with pytest.raises(ValueError, match="--frame 7"):
        render_preview(synth_log, "cam_front", panels, frame=7)
    cfg = SynthConfig(cameras=1, lidar=False, frames=2, width=32, height=16, supersample=1)
    no_lidar = read_log(generate(tmp_path / "n", cfg).root)
    with pytest.raises(ValueError, match="no LiDAR"):
        render_preview(no_lidar, "cam_front", [calibration_from("prior", no_lidar)])
