"""Basin hopping: a camera left in a wrong minimum a set distance away finds its way back,
and a hop that finds nothing better changes nothing."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from soac.calib import CalibrationStopped, descent
from soac.calib.checkpoint import CHECKPOINT_NAME
from soac.calib.config import ConfigError, make_config
from soac.calib.multistart import multistart
from soac.calib.run_control import RunControl
from soac.calib.soac_method import SoacCalibrator
from soac.calibration import calibration_from
from soac.log import DriveLog
from soac.pipeline import run_stages
from soac.synth import SynthConfig
from tests.calib.conftest import tiny_config
from tests.helpers import perturbed_synthetic_log

CAM = "cam_front_left"


@pytest.fixture(scope="module")
def street(tmp_path_factory: pytest.TempPathFactory) -> DriveLog:
    root = tmp_path_factory.mktemp("hop")
    cfg = SynthConfig(cameras=3, lidar=False, frames=10, width=96, height=64, seed=1)
    return perturbed_synthetic_log(root, cfg)


def _trained_at_truth(log: DriveLog, **overrides: object) -> SoacCalibrator:
    """NeRFs trained with every camera at its true pose, calibration still."""
    settings: dict[str, object] = dict(
        epochs=3,
        steps_per_epoch=40,
        patches_per_camera=24,
        resolutions=(32, 64, 128),
        features=8,
        hidden=32,
        proposal_resolutions=((32, 64),),
        proposal_samples=(32,),
        fine_samples=16,
        visibility_resolution=16,
        lr_field=3e-2,
        warmup_epochs=3,
        quality=False,
    )
    cfg = tiny_config(**{**settings, **overrides})
    _, truth = calibration_from("ground-truth", log)
    cal = SoacCalibrator(log, cfg, truth)
    run_stages(cal, assessment=False)
    return cal


@pytest.mark.slow
def test_a_camera_put_1_m_off_along_x_hops_back_to_the_truth(
    street: DriveLog, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Along x only: this small log's NeRFs hardly tell the camera's forward (z) position,
    # and on one machine a start 45° off, ending 0.6 m off in z with a lower loss, won;
    # along x the landscape has one minimum, the truth.
    monkeypatch.setattr(descent, "DIRECTIONS", ((1.0, 0.0), (-1.0, 0.0)))
    # On this small log the loss rises by about 14% 1 m off along x: a gain of 5% decides.
    cal = _trained_at_truth(
        street, steps_per_epoch=120, hop_distances_m=(1.0,), hop_steps=10, hop_min_gain=0.05
    )
    true_t = cal.calib.extrinsic(CAM)[:3, 3].detach().clone()
    off = true_t.clone()
    off[0] += 1.0
    cal.calib.set_translation(CAM, off)
    before = {k: v.detach().clone() for k, v in cal.calib.corrections[CAM].named_parameters()}
    right = cal.calib.extrinsic("cam_front_right").detach().clone()
    hops = multistart(cal, epoch=2)
    assert [h.camera for h in hops] == [CAM]
    hop = hops[0]
    assert hop.offset_m == pytest.approx((-1.0, 0.0))
    assert hop.loss_after < 0.95 * hop.loss_before
    back = cal.calib.extrinsic(CAM)[:3, 3].detach()
    assert float((back - true_t).norm()) < 0.15
    assert "clearly better registration minimum" in hop.describe()
    # The optimizer's moments of the camera that hopped are dropped; the other camera,
    # already at its minimum, is where it was.
    assert all(cal.calib_opt.state.get(p) is None for p in cal.calib.corrections[CAM].parameters())
    assert torch.equal(cal.calib.extrinsic("cam_front_right").detach(), right)
    assert any(
        not torch.equal(v, before[k]) for k, v in cal.calib.corrections[CAM].named_parameters()
    )


def test_a_hop_that_finds_nothing_better_changes_nothing(small_log: DriveLog) -> None:
    base = dict(epochs=3, quality=False)
    plain = SoacCalibrator(small_log, tiny_config(**base))
    run_stages(plain, assessment=False)
    # No start can beat the estimate by 99.9%: every start is tried and refused.
    hopper = SoacCalibrator(
        small_log, tiny_config(**base, hop_fraction=0.5, hop_min_gain=0.999, hop_steps=2)
    )
    calls = []
    register = hopper.camera_registration

    def counted(*args, **kwargs):  # type: ignore[no-untyped-def]
        calls.append(hopper.step)
        return register(*args, **kwargs)

    hopper.camera_registration = counted  # type: ignore[method-assign]
    run_stages(hopper, assessment=False)
    hop_step = 2 * hopper.cfg.steps_per_epoch
    # Two cameras, eight starts each, two steps and a probe per start, one probe each.
    assert calls.count(hop_step) >= 2 * (8 * 2 * 3 + 1)
    assert hopper.multistart_moves == []
    for sid, pose in plain.calib.estimate().items():
        assert hopper.calib.estimate()[sid] == pose, sid


def test_the_hop_comes_after_its_share_of_the_epochs_and_never_last() -> None:
    assert make_config("cpu").hop_epoch == 10  # after 11 of 18 epochs (7/12)
    assert make_config("cpu", {"epochs": 20}).hop_epoch == 11
    assert make_config("cpu", {"epochs": 2}).hop_epoch == 0
    assert make_config("cpu", {"epochs": 1}).hop_epoch is None
    assert make_config("cpu", {"hop_fraction": 0.99}).hop_epoch == 16  # not the last
    assert make_config("cpu", {"hop_fraction": None}).hop_epoch is None
    assert make_config("paper").hop_epoch is None
    for bad in (0.0, 1.0, -0.5):
        with pytest.raises(ConfigError, match="hop_fraction"):
            make_config("cpu", {"hop_fraction": bad})
    with pytest.raises(ConfigError, match="hop_min_gain"):
        make_config("cpu", {"hop_min_gain": 1.0})


def test_a_stop_during_the_hop_is_honoured_and_resume_redoes_it(
    small_log: DriveLog, tmp_path: Path
) -> None:
    cfg = tiny_config(epochs=3, quality=False, hop_fraction=0.5, hop_min_gain=0.0, hop_steps=3)
    whole = SoacCalibrator(small_log, cfg)
    run_stages(whole, assessment=False)
    hop_step = 2 * cfg.steps_per_epoch
    asked = []

    def stop_inside_the_hop() -> bool:
        asked.append(1)
        # The loop asks once per step; the hop asks before each of its own steps.
        return len(asked) > hop_step + 4

    first = SoacCalibrator(small_log, cfg)
    with pytest.raises(CalibrationStopped):
        run_stages(
            first,
            RunControl(should_stop=stop_inside_the_hop, checkpoint_dir=tmp_path),
            assessment=False,
        )
    assert first.step == hop_step and first.pending_epoch_end == 1
    state = torch.load(tmp_path / CHECKPOINT_NAME, weights_only=True)
    assert state["step"] == hop_step and state["pending_epoch_end"] == 1
    resumed = SoacCalibrator(small_log, cfg)
    run_stages(resumed, RunControl(checkpoint_dir=tmp_path), resume=True, assessment=False)
    assert resumed.multistart_moves == whole.multistart_moves
    for sid, pose in whole.calib.estimate().items():
        assert resumed.calib.estimate()[sid] == pose, sid
