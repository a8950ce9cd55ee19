"""Polishing: after the last epoch the cameras are registered again against the frozen NeRFs;
it moves only the cameras, honours a stop, and runs once. Whether it brings them nearer the
truth is a matter for the bench: the test logs' NeRFs are too coarse to have a minimum within
30 cm of it."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import pytest
import torch

from soac.calib import CalibrationStopped
from soac.calib.checkpoint import CHECKPOINT_NAME
from soac.calib.config import CalibConfig, ConfigError, make_config
from soac.calib.dataset import sample_lidar
from soac.calib.descent import frozen_and_unseen
from soac.calib.frozen_registration import register_all
from soac.calib.lidar_height import PROBE_SEED, grid_minimum, search_height, turn_axis
from soac.calib.run_control import RunControl
from soac.calib.soac_method import SoacCalibrator
from soac.log import DriveLog, read_log
from soac.pipeline import run_stages
from soac.synth import SynthConfig, generate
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
        run_stages(cal, assessment=False)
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
    run_stages(cal, assessment=False)
    trained = copy.deepcopy(cal.state())

    def polished(**weights: float | None) -> dict[str, object]:
        cal.load_state(copy.deepcopy(trained))
        cal.cfg = cfg.model_copy(update={"polish_steps": 5, **weights})
        register_all(cal)
        return dict(cal.calib.estimate())

    as_run = polished(polish_w_dssim=None)
    assert polished(polish_w_dssim=cfg.w_dssim) == as_run
    heavier = polished(polish_w_dssim=5 * cfg.w_dssim + 0.5)
    cameras = [c for c in cal.cameras if c != cal.reference]
    assert all(heavier[c] != as_run[c] for c in cameras)
    assert heavier[LIDAR] == as_run[LIDAR]


def _stopped_in_stage_2(log: DriveLog, tmp_path: Path) -> tuple[CalibConfig, SoacCalibrator]:
    """A run stopped inside the registration against the frozen fields, its checkpoint in
    ``tmp_path``, and the same run done whole."""
    cfg = tiny_config(quality=False, polish_steps=4)
    whole = SoacCalibrator(log, cfg)
    run_stages(whole, assessment=False)
    asked = []

    def stop_inside_stage_2() -> bool:
        asked.append(1)
        # Scene training asks once per step, stage 2's descent once per its steps.
        return len(asked) > cfg.total_steps + 2

    first = SoacCalibrator(log, cfg)
    with pytest.raises(CalibrationStopped):
        control = RunControl(should_stop=stop_inside_stage_2, checkpoint_dir=tmp_path)
        run_stages(first, control, assessment=False)
    return cfg, whole


def test_a_stop_during_the_polish_is_honoured_and_resume_polishes_once(
    small_log: DriveLog, tmp_path: Path
) -> None:
    cfg, whole = _stopped_in_stage_2(small_log, tmp_path)
    state = torch.load(tmp_path / CHECKPOINT_NAME, weights_only=True)
    assert state["step"] == cfg.total_steps and not state["frozen_registered"]
    resumed = SoacCalibrator(small_log, cfg)
    run_stages(resumed, RunControl(checkpoint_dir=tmp_path), resume=True, assessment=False)
    assert resumed.calib.estimate() == whole.calib.estimate()
    state = torch.load(tmp_path / CHECKPOINT_NAME, weights_only=True)
    assert state["frozen_registered"]
    # A finished run resumed (as --reassess does) does not polish again.
    again = SoacCalibrator(small_log, cfg)
    run_stages(again, RunControl(checkpoint_dir=tmp_path), resume=True, assessment=False)
    assert again.calib.estimate() == whole.calib.estimate()


def test_a_checkpoint_from_before_the_stage_flag_registers_where_its_epoch_end_was_pending(
    small_log: DriveLog, tmp_path: Path
) -> None:
    # Such a checkpoint marked the registration to come by the last epoch's end left
    # pending, and one that had passed it by none.
    cfg, whole = _stopped_in_stage_2(small_log, tmp_path)
    path = tmp_path / CHECKPOINT_NAME
    state = torch.load(path, weights_only=True)
    del state["frozen_registered"]
    state["pending_epoch_end"] = cfg.epochs - 1
    torch.save(state, path)
    resumed = SoacCalibrator(small_log, cfg)
    run_stages(resumed, RunControl(checkpoint_dir=tmp_path), resume=True, assessment=False)
    assert resumed.frozen_registered
    assert resumed.calib.estimate() == whole.calib.estimate()
    registered = resumed.calib.estimate()
    state = torch.load(path, weights_only=True)
    del state["frozen_registered"]
    torch.save(state, path)
    again = SoacCalibrator(small_log, cfg)
    again.load_state(state)
    assert again.frozen_registered
    assert again.calib.estimate() == registered


def test_the_height_search_moves_the_lidar_along_the_turn_axis_alone(small_log: DriveLog) -> None:
    cfg = tiny_config(quality=False, polish_steps=0)
    cal = SoacCalibrator(small_log, cfg)
    run_stages(cal, assessment=False)
    fields = _fields(cal)
    axis = turn_axis(cal).double()
    assert abs(float(axis[1])) > 0.95  # a level drive turns about the camera's y
    estimate = cal.calib.estimate()
    before = estimate[LIDAR]
    t0 = torch.tensor(before.translation, dtype=torch.float64)
    usable = cal.usable_nerfs(cfg.epochs - 1)

    def loss() -> float:
        torch.manual_seed(PROBE_SEED)
        gen = torch.Generator().manual_seed(3)
        batch = sample_lidar(cal.lidars[LIDAR], cal.cfg.polish_lidar_rays, gen)
        with torch.no_grad():
            reg = cal.lidar_registration(LIDAR, batch, usable, gen, with_scans=False)
        assert reg is not None
        return float(reg.loss)

    start_loss = loss()
    cal.cfg = cfg.model_copy(update={"polish_lidar_height_m": 0.3})
    with frozen_and_unseen(cal):
        moved = search_height(cal, LIDAR, usable, torch.Generator().manual_seed(3))
    after = cal.calib.estimate()[LIDAR]
    step = torch.tensor(after.translation, dtype=torch.float64) - t0
    assert abs(moved) <= 0.3 + 1e-9
    assert torch.allclose(step, moved * axis, atol=1e-4), (step, moved)
    assert after.rotation == before.rotation and after.time_offset_s == before.time_offset_s
    assert loss() <= start_loss + 1e-6
    assert all(cal.calib.estimate()[c] == estimate[c] for c in cal.cameras)
    after_fields = _fields(cal)
    assert all(torch.equal(fields[k][n], after_fields[k][n]) for k in fields for n in fields[k])


def test_the_grid_finds_the_deeper_minimum_past_a_barrier_and_keeps_to_its_span() -> None:
    # Seed 0's profile (module docstring): a shallow minimum where the LiDAR sits, and the
    # deeper one 47 cm below, past a rise.
    def profile(x: float) -> float:
        return 0.855 - 0.016 * math.exp(-(((x + 0.473) / 0.06) ** 2)) + 0.02 * (x + 0.2) ** 2

    assert grid_minimum(profile, 0.75) == pytest.approx(-0.47, abs=0.011)
    assert abs(grid_minimum(profile, 0.3)) <= 0.3 + 1e-9
    assert grid_minimum(lambda x: (x - 0.123) ** 2, 0.5) == pytest.approx(0.12, abs=1e-9)
    assert grid_minimum(lambda x: -x, 0.3) == pytest.approx(0.3)
    assert grid_minimum(lambda x: math.inf, 0.3) == 0.0  # nothing seen: stays


def test_a_straight_drive_has_no_turn_axis_and_the_cameras_y_stands_in(
    tmp_path: Path,
) -> None:
    cfg = SynthConfig(cameras=1, lidar=True, frames=6, width=32, height=20, supersample=1,
                      motion="straight", seed=3)  # fmt: skip
    log = read_log(generate(tmp_path / "straight", cfg).root)
    cal = SoacCalibrator(log, tiny_config(quality=False))
    assert torch.equal(turn_axis(cal), torch.tensor([0.0, 1.0, 0.0]))


def test_a_run_searches_its_lidars_height_where_asked_and_says_so(small_log: DriveLog) -> None:
    cal = SoacCalibrator(small_log, tiny_config(quality=False, polish_lidar_height_m=0.3))
    messages: list[str] = []
    run_stages(cal, RunControl(lambda ev: messages.append(ev.message)), assessment=False)
    assert any("registration against the frozen NeRFs: each LiDAR's height" in m for m in messages)
    plain = SoacCalibrator(small_log, tiny_config(quality=False))
    run_stages(plain, assessment=False)
    a, b = plain.calib.estimate(), cal.calib.estimate()
    assert all(a[c] == b[c] for c in cal.cameras)
    assert a[LIDAR].rotation == b[LIDAR].rotation
    with pytest.raises(ConfigError, match="polish_lidar_height_m"):
        make_config("cpu", {"polish_lidar_height_m": 2.0})
