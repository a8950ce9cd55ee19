"""Reference NeRF draws in the polish: each end is the one-NeRF polish against that draw,
the estimate their robust mean, the run's NeRFs untouched, a stop honoured."""

from __future__ import annotations

import copy
import math

import pytest
import roma
import torch

from soac.calib.config import ConfigError, make_config
from soac.calib.descent import frozen_and_unseen, registered_cameras
from soac.calib.frozen_registration import POLISH_SEED_OFFSET, centre_by_loss, register_all
from soac.calib.lidar_height import _loss_along, turn_axis
from soac.calib.reference_draws import (
    DrawInputs,
    End,
    combine_ends,
    draw_seeds,
    end_of,
    summed_probe_step,
    train_reference_draw,
    train_reference_draws,
)
from soac.calib.run_control import RunControl
from soac.calib.soac_method import SoacCalibrator
from soac.calib.visibility import VisibilityGrid
from soac.geometry.se3 import euler_xyz_to_rotmat, rotation_angle_deg
from soac.log import DriveLog
from soac.nerf.renderer import VolumeRenderer
from soac.pipeline import run_stages
from tests.calib.conftest import tiny_config

LIDAR = "lidar_top"


def _end(deg: tuple[float, float, float], t: tuple[float, float, float], dt: float) -> End:
    R = euler_xyz_to_rotmat(torch.tensor(deg, dtype=torch.float64))
    return End(R, torch.tensor(t, dtype=torch.float64), dt)


def test_ends_are_averaged_and_one_in_another_minimum_is_left_out() -> None:
    ends = [
        _end((0.0, 0.0, 0.0), (1.00, 0.0, 0.0), 0.010),
        _end((0.1, 0.0, 0.0), (1.02, 0.0, 0.0), 0.012),
        _end((0.0, 4.9, 0.0), (1.44, 0.0, 0.0), 0.050),  # another minimum
        _end((0.2, 0.0, 0.0), (1.04, 0.0, 0.0), 0.014),
    ]
    mean, spread = combine_ends(ends, outlier_deg=1.0, outlier_cm=20.0)
    assert spread.draws == 4 and spread.left_out == [2]
    assert spread.farthest_deg == pytest.approx(4.9, abs=0.2)
    assert torch.allclose(mean.translation, torch.tensor([1.02, 0.0, 0.0], dtype=torch.float64))
    assert mean.time_offset_s == pytest.approx(0.012)
    assert float(rotation_angle_deg(mean.rotation, ends[1].rotation)) < 0.01
    assert torch.allclose(mean.rotation @ mean.rotation.T, torch.eye(3, dtype=torch.float64))
    # Three ends 2 cm apart along a line: sample deviation 2 cm, its mean's 2/√3 cm.
    assert spread.translation_cm == pytest.approx(2 / 3**0.5, rel=1e-6)
    assert spread.time_ms == pytest.approx(2 / 3**0.5, rel=1e-6)
    assert "1 left out" in spread.describe()


def test_the_run_nerfs_end_is_kept_relative_to_the_mean_unless_left_out() -> None:
    ends = [
        _end((0.0, 0.0, 0.0), (1.00, 0.0, 0.0), 0.010),
        _end((0.2, 0.0, 0.0), (1.04, 0.0, 0.0), 0.014),
        _end((0.1, 0.0, 0.0), (1.03, 0.06, 0.0), 0.018),
    ]
    mean, spread = combine_ends(ends, outlier_deg=1.0, outlier_cm=20.0)
    assert spread.run_end_delta is not None
    delta = torch.tensor(spread.run_end_delta, dtype=torch.float64)
    # Applied to the mean as the probes apply a Δ, it leads to draw 0's end.
    R = roma.rotvec_to_rotmat(delta[:3]) @ mean.rotation
    assert float(rotation_angle_deg(R, ends[0].rotation)) < 1e-6
    assert torch.allclose(mean.translation + delta[3:6], ends[0].translation)
    assert mean.time_offset_s + float(delta[6]) == pytest.approx(ends[0].time_offset_s)
    # The mean lies at (3.07 / 3, 0.02, 0) m.
    assert 100 * float(delta[3:6].norm()) == pytest.approx(100 * math.hypot(1.0 - 3.07 / 3, 0.02))
    far = _end((0.0, 4.9, 0.0), (1.44, 0.0, 0.0), 0.050)
    _, without = combine_ends([far, *ends], outlier_deg=1.0, outlier_cm=20.0)
    assert without.left_out == [0] and without.run_end_delta is None


def test_a_translation_far_from_the_others_is_left_out_and_one_end_has_no_spread() -> None:
    near = _end((0.0, 0.0, 0.0), (0.5, 0.1, 0.0), 0.0)
    far = _end((0.0, 0.0, 0.0), (0.5, 0.1, 0.3), 0.0)
    _, spread = combine_ends([near, copy.deepcopy(near), far], 1.0, 20.0)
    assert spread.left_out == [2] and spread.farthest_cm == pytest.approx(30.0)
    assert spread.translation_cm == spread.rotation_deg == spread.time_ms == 0.0
    _, alone = combine_ends([near], 1.0, 20.0)
    assert alone.draws == 1 and alone.left_out == [] and alone.translation_cm == 0.0
    with pytest.raises(ValueError):
        combine_ends([], 1.0, 20.0)


def test_a_centre_chosen_by_loss_keeps_the_minority_that_left_a_second_minimum() -> None:
    left = _end((0.1, 0.0, 0.0), (1.00, 0.0, 0.0), 0.010)  # left the second minimum
    stayed = [
        _end((0.0, 5.0, 0.0), (1.60, 0.0, 0.40), 0.030),
        _end((0.0, 4.0, 0.0), (1.55, 0.0, 0.35), 0.028),
    ]
    ends = [left, *stayed]
    _, medoid = combine_ends(ends, 1.0, 20.0)
    assert medoid.left_out and 0 in medoid.left_out and medoid.centred_by == "medoid"
    assert medoid.centre in (1, 2) and medoid.run_end_delta is None
    mean, spread = combine_ends(ends, 1.0, 20.0, centre_by_loss=0)
    assert spread.centre == 0 and spread.centred_by == "loss" and spread.left_out == [1, 2]
    assert torch.allclose(mean.translation, left.translation)
    assert "draw 0's, with the lowest registration loss" in spread.describe()
    with pytest.raises(ValueError, match="centre_by_loss 3"):
        combine_ends(ends, 1.0, 20.0, centre_by_loss=3)


def test_a_camera_can_be_set_to_a_pose_and_time_offset(small_log: DriveLog) -> None:
    cal = SoacCalibrator(small_log, tiny_config(quality=False))
    cid = "cam_front_left"
    target = _end((1.0, -2.0, 0.5), (0.3, -0.2, 0.1), 0.02)
    cal.calib.set_rotation(cid, target.rotation)
    cal.calib.set_translation(cid, target.translation)
    cal.calib.set_time_offset(cid, target.time_offset_s)
    now = end_of(cal, cid)
    assert float(rotation_angle_deg(now.rotation, target.rotation)) < 1e-3
    assert torch.allclose(now.translation, target.translation, atol=1e-5)
    assert now.time_offset_s == pytest.approx(0.02, abs=1e-6)


def _polish_config(**overrides: object) -> dict[str, object]:
    return {"quality": False, "polish_steps": 3, **overrides}


def _weights(cal: SoacCalibrator) -> dict[str, dict[str, torch.Tensor]]:
    return {k: {n: t.clone() for n, t in r.state_dict().items()} for k, r in cal.renderers.items()}


@pytest.fixture(scope="module")
def trained(small_log: DriveLog) -> dict[str, object]:
    """A tiny run stopped before its polish: the state the polishes below start from."""
    cal = SoacCalibrator(small_log, tiny_config(**_polish_config(polish_steps=0)))
    run_stages(cal, assessment=False)
    return cal.state()


def _at(log: DriveLog, state: dict[str, object], **overrides: object) -> SoacCalibrator:
    cal = SoacCalibrator(log, tiny_config(**_polish_config(**overrides)))
    cal.load_state(copy.deepcopy(state))
    return cal


def test_each_end_is_the_polish_against_that_draw_and_the_estimate_their_mean(
    small_log: DriveLog, trained: dict[str, object]
) -> None:
    cal = _at(small_log, trained, polish_reference_draws=3)
    ref = cal.reference
    before = _weights(cal)
    run_nerf, lidar = cal.renderers[ref], cal.calib.extrinsic(LIDAR).detach().clone()
    assert register_all(cal)
    assert cal.renderers[ref] is run_nerf
    after = _weights(cal)
    assert all(torch.equal(before[k][n], after[k][n]) for k in before for n in before[k])
    assert all(p.requires_grad for r in cal.renderers.values() for p in r.parameters())
    assert torch.equal(cal.calib.extrinsic(LIDAR).detach(), lidar)
    cameras = [c for c in cal.cameras if c != ref and ref in cal.camera_nerfs[c]]
    assert cameras and set(cal.draws) == set(cameras)

    # The same ends one by one: the run's NeRF, then each draw in its place.
    ends: dict[str, list[End]] = {c: [] for c in cameras}
    for k in range(3):
        one = _at(small_log, trained, polish_reference_draws=1)
        if k > 0:
            # As in the polish, its descent goes on from the torch state the training left.
            one.renderers[ref], one.grids[ref] = _draw(one, k, 2)
        assert register_all(one)
        for c in cameras:
            ends[c].append(end_of(one, c))
    assert len({float(ends[cameras[0]][k].translation[0]) for k in range(3)}) == 3
    for c in cameras:
        mean, spread = combine_ends(ends[c], cal.cfg.polish_outlier_deg, cal.cfg.polish_outlier_cm)
        got = end_of(cal, c)
        assert spread == cal.draws[c]
        assert float(rotation_angle_deg(got.rotation, mean.rotation)) < 1e-3
        assert torch.allclose(got.translation, mean.translation, atol=1e-5)
        assert got.time_offset_s == pytest.approx(mean.time_offset_s, abs=1e-6)


def _draw(cal: SoacCalibrator, k: int, count: int) -> tuple[VolumeRenderer, VisibilityGrid]:
    """Draw ``k`` of ``count`` as stage 2 trains them where no process did: all at once."""
    seeds = [draw_seeds(cal.cfg.seed, j) for j in range(1, count + 1)]
    return train_reference_draws(DrawInputs.of(cal), seeds)[k - 1]


def _ends_and_nerfs(
    log: DriveLog, state: dict[str, object], draws: int, **overrides: object
) -> tuple[dict[str, list[End]], list[tuple[object, object]]]:
    """Each camera's end polished against the run's NeRF and each draw in its place, one
    by one, and those NeRFs."""
    ends: dict[str, list[End]] = {}
    nerfs = []
    for k in range(draws):
        one = _at(log, state, **overrides)
        ref = one.reference
        if k > 0:
            one.renderers[ref], one.grids[ref] = _draw(one, k, draws - 1)
        nerfs.append((one.renderers[ref], one.grids[ref]))
        assert register_all(one)
        for c in registered_cameras(one, one.usable_nerfs(one.cfg.epochs - 1)):
            ends.setdefault(c, []).append(end_of(one, c))
    return ends, nerfs


def test_where_the_ends_disagree_the_centre_is_the_end_of_lowest_loss(
    small_log: DriveLog, trained: dict[str, object]
) -> None:
    # Thresholds no two ends meet: every camera's ends disagree.
    tight = {"polish_outlier_deg": 1e-6, "polish_outlier_cm": 1e-6}
    cal = _at(small_log, trained, polish_reference_draws=3, **tight)
    assert register_all(cal)
    ends, nerfs = _ends_and_nerfs(small_log, trained, 3, polish_reference_draws=1, **tight)
    probe = _at(small_log, trained, **tight)
    usable = probe.usable_nerfs(probe.cfg.epochs - 1)
    assert set(cal.draws) == set(ends)
    for c, its_ends in ends.items():
        centre = centre_by_loss(probe, c, its_ends, nerfs, usable)  # type: ignore[arg-type]
        spread = cal.draws[c]
        assert spread.centred_by == "loss" and spread.centre == centre
        assert spread.left_out == [k for k in range(3) if k != centre]
        got = end_of(cal, c)
        assert torch.allclose(got.translation, its_ends[centre].translation, atol=1e-5)


def test_the_end_of_lowest_loss_is_the_polished_one_not_one_a_metre_off(
    small_log: DriveLog, trained: dict[str, object]
) -> None:
    cal = _at(small_log, trained, polish_reference_draws=1, polish_steps=60)
    assert register_all(cal)
    usable = cal.usable_nerfs(cal.cfg.epochs - 1)
    ref = cal.reference
    nerfs = [(cal.renderers[ref], cal.grids[ref])]
    for c in registered_cameras(cal, usable):
        here = end_of(cal, c)
        metre = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
        off = End(here.rotation, here.translation + metre, here.time_offset_s)
        assert centre_by_loss(cal, c, [off, here], nerfs, usable) == 1
        assert centre_by_loss(cal, c, [here, off], nerfs, usable) == 0


#: Overrides under which the tiny run's NeRFs are sharp enough that a probe's Gauss-Newton
#: step lowers its loss (at the tiny config's six steps of four patches none does, and every
#: step is zero; 20 steps of 16 patches were on the edge, zero under another draw of the
#: sampling jitter); time known, as a six-frame drive cannot place a time step inside its
#: trajectory.
SHARPER = {"steps_per_epoch": 30, "patches_per_camera": 24, "lr_field": 3e-2, "learn_time": False}


@pytest.fixture(scope="module")
def sharper(small_log: DriveLog) -> dict[str, object]:
    """``trained``, with NeRFs trained long enough that a probe's optimum step is not zero."""
    cal = SoacCalibrator(small_log, tiny_config(**_polish_config(polish_steps=0, **SHARPER)))
    run_stages(cal, assessment=False)
    return cal.state()


def test_with_quality_on_each_drawn_camera_keeps_the_probe_optimum_over_its_draws(
    small_log: DriveLog, sharper: dict[str, object]
) -> None:
    # What the assessment reports as the distance to the probe's optimum: measured from
    # the mean of the ends, through every kept draw's NeRF at once (summed_probe_step).
    cal = _at(small_log, sharper, polish_reference_draws=2, quality=True, **SHARPER)
    assert register_all(cal)
    _, nerfs = _ends_and_nerfs(small_log, sharper, 2, polish_reference_draws=1, **SHARPER)
    cameras = [c for c in cal.draws if c in cal.cameras]
    assert cameras
    ref, run_nerf = cal.reference, (cal.renderers[cal.reference], cal.grids[cal.reference])
    for c in cameras:
        spread = cal.draws[c]
        assert spread.summed_probe_step is not None
        assert spread.left_out == []
        # From the mean, where the polish left the camera (the step is sensitive to where it
        # starts: the mean set again through the bounded corrections moves it by 1e-4).
        with frozen_and_unseen(cal):
            want = summed_probe_step(cal, c, nerfs, [0, 1])  # type: ignore[arg-type]
            alone = [summed_probe_step(cal, c, nerfs, [k]) for k in (0, 1)]  # type: ignore[arg-type]
        cal.renderers[ref], cal.grids[ref] = run_nerf
        assert want is not None and len(want) == 6
        assert max(abs(x) for x in want) > 1e-3, want
        assert spread.summed_probe_step == pytest.approx(want, rel=1e-6, abs=1e-9)
        # Both draws' NeRFs count: through either alone the optimum lies elsewhere.
        for one in alone:
            assert one is not None and one != pytest.approx(want, rel=1e-3, abs=1e-6)
    off = _at(small_log, sharper, polish_reference_draws=2, **SHARPER)
    assert register_all(off)
    assert all(off.draws[c].summed_probe_step is None for c in cameras)


def test_sensors_no_draw_moves_keep_their_polish_against_the_run_nerf(
    small_log: DriveLog, trained: dict[str, object]
) -> None:
    # The LiDAR's height searched against the front-left camera's NeRF alone: redrawing
    # the reference's does not move it, and each draw's polish starts again from the
    # state before the polish.
    search = {"polish_lidar_height_m": 0.3, "lidar_nerfs": "reference"}
    states = []
    for draws in (1, 2):
        cal = _at(small_log, trained, polish_reference_draws=draws, **search)
        cal.lidar_nerfs = ["cam_front_left"]
        before = end_of(cal, LIDAR)
        assert register_all(cal)
        assert LIDAR not in cal.draws and (draws == 1 or cal.draws)
        states.append(end_of(cal, LIDAR))
    assert not torch.equal(states[0].translation, before.translation)
    # Set again through the bounded corrections: equal to float precision.
    assert torch.allclose(states[1].translation, states[0].translation, atol=1e-6)
    assert torch.allclose(states[1].rotation, states[0].rotation, atol=1e-6)


def test_a_polished_lidars_height_is_the_minimum_of_its_loss_summed_over_the_draws(
    small_log: DriveLog, trained: dict[str, object]
) -> None:
    search = {"polish_steps": 0, "polish_lidar_height_m": 0.3, "lidar_nerfs": "reference"}
    cal = _at(small_log, trained, **search, polish_reference_draws=2)
    start = end_of(cal, LIDAR)
    assert register_all(cal)
    assert set(cal.draws) == {LIDAR}
    spread = cal.draws[LIDAR]
    assert spread.centred_by == "summed" and spread.draws == 2 and spread.left_out == []
    assert "summed over 2 of 2 draws" in spread.describe()
    got = end_of(cal, LIDAR)
    ref = cal.reference
    nerfs = [(cal.renderers[ref], cal.grids[ref])]
    nerfs.append(train_reference_draw(DrawInputs.of(cal), *draw_seeds(cal.cfg.seed, 1)))
    # Each draw alone, searched from the same start as a one-NeRF polish searches it.
    own = []
    for renderer, grid in nerfs:
        one = _at(small_log, trained, **search)
        one.renderers[ref], one.grids[ref] = renderer, grid
        assert register_all(one)
        own.append(end_of(one, LIDAR))
    axis = turn_axis(cal).double()
    offset = float((got.translation - start.translation) @ axis)
    assert torch.allclose(got.translation, start.translation + offset * axis, atol=1e-5)
    assert float(rotation_angle_deg(got.rotation, start.rotation)) < 1e-4
    # The summed loss, on the search's rays, every centimetre: its lowest is the end's.
    usable = cal.usable_nerfs(cal.cfg.epochs - 1)
    cal.calib.set_translation(LIDAR, start.translation)
    gen = torch.Generator().manual_seed(cal.cfg.seed + POLISH_SEED_OFFSET + 1)
    with frozen_and_unseen(cal):
        loss_at, _ = _loss_along(cal, LIDAR, usable, gen)
        grid_m = [k / 100 for k in range(-30, 31)]
        summed = dict.fromkeys(grid_m, 0.0)
        for renderer, grid in nerfs:
            cal.renderers[ref], cal.grids[ref] = renderer, grid
            for x in grid_m:
                summed[x] += loss_at(x)
    lowest = min(summed, key=summed.__getitem__)
    assert abs(offset - lowest) <= 0.01 + 1e-6, (offset, lowest)
    # Two draws: leaving either out leaves the other's minimum, so the jackknife's standard
    # error is half their distance (each placed between grid points, hence the centimetre).
    own_cm = [100 * float((e.translation - start.translation) @ axis) for e in own]
    assert spread.translation_cm == pytest.approx(abs(own_cm[0] - own_cm[1]) / 2, abs=1.0)
    assert spread.rotation_deg == 0.0 and spread.time_ms == 0.0
    # Where draw 0's own search ended, for the assessment's probes through the run's NeRF.
    assert spread.run_end_delta is not None
    delta = torch.tensor(spread.run_end_delta[3:6], dtype=torch.float64)
    assert torch.allclose(got.translation + delta, own[0].translation, atol=1e-5)


def test_one_draw_is_the_plain_polish(small_log: DriveLog, trained: dict[str, object]) -> None:
    cal = _at(small_log, trained, polish_reference_draws=1)
    assert register_all(cal) and cal.draws == {}


def test_the_draws_are_kept_in_the_checkpoint(
    small_log: DriveLog, trained: dict[str, object]
) -> None:
    cal = _at(small_log, trained, polish_reference_draws=2)
    assert register_all(cal)
    again = _at(small_log, cal.state(), polish_reference_draws=2)
    assert again.draws == cal.draws and again.draws


def test_a_stop_while_a_draw_trains_leaves_the_run_as_it_was(
    small_log: DriveLog, trained: dict[str, object]
) -> None:
    cal = _at(small_log, trained, polish_reference_draws=3)
    ref = cal.reference
    calib = {k: v.clone() for k, v in cal.calib.state_dict().items()}
    run_nerf = cal.renderers[ref]
    steps = cal.cfg.polish_steps * len(registered_cameras(cal, cal.usable_nerfs(1)))
    asked: list[int] = []

    def stop_in_the_first_draw() -> bool:
        asked.append(1)
        return len(asked) > steps + 2  # past the run's NeRF's polish, inside the training

    assert not register_all(cal, stop_in_the_first_draw)
    assert cal.renderers[ref] is run_nerf and cal.draws == {}
    assert all(torch.equal(calib[k], v) for k, v in cal.calib.state_dict().items())
    assert all(p.requires_grad for r in cal.renderers.values() for p in r.parameters())


def test_draw_settings_are_refused_by_name_and_the_cpu_preset_draws_five() -> None:
    for field, bad in (
        ("polish_reference_draws", 0),
        ("polish_outlier_deg", 0.0),
        ("polish_outlier_cm", -1.0),
    ):
        with pytest.raises(ConfigError, match=field):
            make_config("cpu", {field: bad})
    assert make_config("cpu").polish_reference_draws == 5
    assert make_config("paper").polish_reference_draws == 1


def test_the_run_says_when_its_polish_trains_draws(small_log: DriveLog) -> None:
    # In place: tests/calib/test_background.py has the draws trained beside the run.
    overrides = _polish_config(polish_reference_draws=2, polish_draws_beside=False)
    cal = SoacCalibrator(small_log, tiny_config(**overrides))
    messages: list[str] = []
    run_stages(cal, RunControl(lambda ev: messages.append(ev.message)), assessment=False)
    assert any("2 draws of the reference NeRF (1 trained now)" in m for m in messages)
    assert set(cal.draws)


def test_draws_trained_as_one_ensemble_are_the_draws_trained_alone(
    small_log: DriveLog, monkeypatch: pytest.MonkeyPatch
) -> None:
    # With the sampling jitter fixed (the one thing an ensemble draws for all its members at
    # once), each member's training is its draw's alone: same start, patches and steps.
    def no_jitter(*size: object, **kw: object) -> torch.Tensor:
        shape = size[0] if len(size) == 1 and not isinstance(size[0], int) else size
        return torch.full(tuple(shape), 0.5, device=kw.get("device"))  # type: ignore[arg-type]

    monkeypatch.setattr(torch, "rand", no_jitter)
    cal = SoacCalibrator(small_log, tiny_config(quality=False, epochs=2, steps_per_epoch=3))
    inputs = DrawInputs.of(cal)
    seeds = [draw_seeds(cal.cfg.seed, k) for k in (1, 2)]
    together = train_reference_draws(inputs, seeds)
    for (torch_seed, patch_seed), (renderer, grid) in zip(seeds, together, strict=True):
        alone, alone_grid = train_reference_draw(inputs, torch_seed, patch_seed)
        mine = dict(renderer.named_parameters())
        for name, p in alone.named_parameters():
            assert torch.allclose(mine[name], p, atol=1e-5, rtol=1e-4), name
        assert torch.equal(grid.state(), alone_grid.state())
        assert not any(p.requires_grad for p in renderer.parameters())
    first, second = (dict(r.named_parameters()) for r, _ in together)
    assert not torch.allclose(
        first["field.density_net.0.weight"], second["field.density_net.0.weight"]
    )


def test_stage_2_without_a_draw_process_trains_its_draws_at_once(
    small_log: DriveLog, trained: dict[str, object], monkeypatch: pytest.MonkeyPatch
) -> None:
    import soac.calib.frozen_registration as stage

    calls: list[int] = []
    real = stage.train_reference_draws

    def counted(inputs: DrawInputs, seeds: list[tuple[int, int]], *a: object) -> object:
        calls.append(len(seeds))
        return real(inputs, seeds, *a)  # type: ignore[arg-type]

    monkeypatch.setattr(stage, "train_reference_draws", counted)
    cal = _at(small_log, trained, polish_reference_draws=3)
    assert cal.draw_process is None
    assert register_all(cal)
    assert calls == [2]  # draws 1 and 2, in one ensemble
    assert cal.draws and all(d.draws == 3 for d in cal.draws.values())
