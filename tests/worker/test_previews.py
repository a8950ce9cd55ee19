"""A finished job's previews: which frames, and the files the API serves."""

from __future__ import annotations

import io
from pathlib import Path

from PIL import Image

from service.storage import Storage
from soac.log import read_log
from soac.synth import SynthConfig, generate
from worker.previews import preview_frames, write_previews


def test_frames_spread_inside_the_log() -> None:
    assert preview_frames(40, 1) == [20]
    assert preview_frames(40, 3) == [10, 20, 29]
    assert preview_frames(3, 5) == [0, 1, 2]  # no more frames than the log has
    assert preview_frames(0, 3) == []


def test_panels_per_frame_and_the_stacked_middle(tmp_path: Path) -> None:
    cfg = SynthConfig(cameras=2, lidar=True, frames=6, width=48, height=32, supersample=1, seed=1)
    log = read_log(generate(tmp_path / "log", cfg).root)
    prior = log.priors()
    truth = log.ground_truth()
    assert truth is not None
    storage = Storage(tmp_path / "data")
    done = write_previews(storage, "job_0123456789abcdef", log, prior, truth, 2)
    assert set(done) == {s.id for s in log.manifest.cameras}
    folder = storage.previews_dir("job_0123456789abcdef")
    for cam, frames in done.items():
        assert frames == preview_frames(6, 2)
        for k in frames:
            a = (folder / cam / f"{k}-prior.png").read_bytes()
            b = (folder / cam / f"{k}-calibrated.png").read_bytes()
            assert a != b  # the prior is off the ground truth, so the points land elsewhere
        stacked = Image.open(io.BytesIO((folder / f"{cam}.png").read_bytes()))
        panel = Image.open(folder / cam / f"{frames[len(frames) // 2]}-prior.png")
        assert stacked.height == 2 * panel.height and stacked.width == panel.width


def test_a_log_without_lidar_has_no_previews(tmp_path: Path) -> None:
    cfg = SynthConfig(cameras=2, lidar=False, frames=4, width=32, height=24, supersample=1)
    log = read_log(generate(tmp_path / "log", cfg).root)
    storage = Storage(tmp_path / "data")
    assert write_previews(storage, "job_0123456789abcdef", log, log.priors(), log.priors(), 3) == {}
