"""Polishing: after the last epoch the cameras are registered again against the frozen NeRFs;
it moves only the cameras, honours a stop, and runs once. Whether it brings them nearer the
truth is a matter for the bench: the test logs' NeRFs are too coarse to have a minimum within
30 cm of it."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import torch

from soac.calib import CalibrationStopped
from soac.calib.checkpoint import CHECKPOINT_NAME
from soac.calib.polish import polish
from soac.calib.soac_method import SoacCalibrator
from soac.log import DriveLog
from tests.calib.conftest import tiny_config

LIDAR = "lidar_top"


def _fields(cal: SoacCalibrator) -> dict[str, dict[str, torch.Tensor]]:
    return {k: {n: t.clone() for n, t in r.state_dict().items()} for k, r in cal.renderers.items()}


def test_polish_moves_the_cameras_alone_and_leaves_the_nerfs_and_the_lidar(
    small_log: DriveLog,
) -> None:
    runs = {}
    for steps in (0, 5):
        cal = SoacCalibrator(small_log, tiny_config(quality=False, polish_steps=steps))
        cal.run()
        runs[steps] = cal
    plain, polished = runs[0], runs[5]
    a, b = plain.calib.estimate(), polished.calib.estimate()
    assert a[LIDAR] == b[LIDAR]
    cameras = [c for c in polished.cameras if c != polished.reference]
    assert all(a[c] != b[c] for c in cameras)
    fa, fb = _fields(plain), _fields(polished)
    assert all(torch.equal(fa[k][n], fb[k][n]) for k in fa for n in fa[k])


def test_the_polish_weighs_dssim_by_its_own_weight_where_one_is_set(
    small_log: DriveLog,
) -> None:
    cfg = tiny_config(quality=False, polish_steps=0)
    cal = SoacCalibrator(small_log, cfg)
    cal.run()
    trained = copy.deepcopy(cal.state())

    def polished(**weights: float | None) -> dict[str, object]:
        cal.load_state(copy.deepcopy(trained))
        cal.cfg = cfg.model_copy(update={"polish_steps": 5, **weights})
        polish(cal)
        return dict(cal.calib.estimate())

    as_run = polished(polish_w_dssim=None)
    assert polished(polish_w_dssim=cfg.w_dssim) == as_run
    heavier = polished(polish_w_dssim=5 * cfg.w_dssim + 0.5)
    cameras = [c for c in cal.cameras if c != cal.reference]
    assert all(heavier[c] != as_run[c] for c in cameras)
    assert heavier[LIDAR] == as_run[LIDAR]


def test_a_stop_during_the_polish_is_honoured_and_resume_polishes_once(
    small_log: DriveLog, tmp_path: Path
) -> None:
    cfg = tiny_config(quality=False, polish_steps=4)
    whole = SoacCalibrator(small_log, cfg)
    whole.run()
    total = cfg.total_steps
    asked = []

    def stop_inside_the_polish() -> bool:
        asked.append(1)
        return len(asked) > total + 2  # the loop asks once per step, the polish per step

    first = SoacCalibrator(small_log, cfg)
    with pytest.raises(CalibrationStopped):
        first.run(should_stop=stop_inside_the_polish, checkpoint_dir=tmp_path)
    state = torch.load(tmp_path / CHECKPOINT_NAME, weights_only=True)
    assert state["step"] == total and state["pending_epoch_end"] == cfg.epochs - 1
    resumed = SoacCalibrator(small_log, cfg)
    resumed.run(checkpoint_dir=tmp_path, resume=True)
    assert resumed.calib.estimate() == whole.calib.estimate()
    state = torch.load(tmp_path / CHECKPOINT_NAME, weights_only=True)
    assert state["pending_epoch_end"] is None
    # A finished run resumed (as --reassess does) does not polish again.
    again = SoacCalibrator(small_log, cfg)
    again.run(checkpoint_dir=tmp_path, resume=True)
    assert again.calib.estimate() == whole.calib.estimate()
