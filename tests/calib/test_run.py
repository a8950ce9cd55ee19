"""The optimizer's loop: progress, stop, checkpoints and resume, both methods."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from PIL import Image

from soac.calib import CalibrationStopped
from soac.calib.checkpoint import CHECKPOINT_NAME
from soac.calib.config import ConfigError, make_config
from soac.calib.moisst import MoisstCalibrator
from soac.calib.run_control import RunControl
from soac.calib.soac_method import SoacCalibrator
from soac.log import DriveLog, read_log
from soac.pipeline import calibrate, run_stages
from tests.calib.conftest import tiny_config


@pytest.mark.parametrize("method", ["soac", "moisst"])
def test_runs_and_reports(small_log: DriveLog, method: str) -> None:
    events = []
    result = calibrate(small_log, tiny_config(method=method), progress=events.append)
    assert result.method == method
    assert set(result.sensors) == {s.id for s in small_log.manifest.sensors}
    assert result.sensors[small_log.reference].translation == [0.0, 0.0, 0.0]
    phases = [e.phase for e in events]
    # Training ends with "trained"; the quality assessment after it says so too.
    assert phases[0] == "setup" and phases[-3:] == ["trained", "assess", "done"]
    done = events[-1]
    assert done.step == done.steps == 6 and events[-3].step == 6
    assert done.fraction == 1.0
    assert set(done.estimates) == {"cam_front_left", "cam_front_right", "lidar_top"}
    assert events[-3].estimates == done.estimates
    assert any(k.startswith("nerf/") for k in done.losses)
    moved = [r.change_from_prior for sid, r in result.sensors.items() if sid != small_log.reference]
    assert any(c.rotation_deg > 0 for c in moved)


def test_stop_is_honoured_and_resume_continues(small_log: DriveLog, tmp_path: Path) -> None:
    cfg = tiny_config(epochs=3)
    calls = {"n": 0}

    def stop_after_four() -> bool:
        calls["n"] += 1
        return calls["n"] > 4

    with pytest.raises(CalibrationStopped) as exc:
        calibrate(small_log, cfg, should_stop=stop_after_four, checkpoint_dir=tmp_path)
    assert exc.value.step == 4
    saved = torch.load(tmp_path / CHECKPOINT_NAME, weights_only=True)
    assert saved["step"] == 4
    events = []
    resumed = calibrate(
        small_log, cfg, checkpoint_dir=tmp_path, resume=True, progress=events.append
    )
    steps_run = [e.step for e in events if e.phase in ("train", "checkpoint")]
    assert min(steps_run) > 4
    straight = calibrate(small_log, cfg)
    for sid, r in straight.sensors.items():
        a = resumed.sensors[sid]
        assert a.translation == pytest.approx(r.translation, abs=1e-5)
        assert a.time_offset_s == pytest.approx(r.time_offset_s, abs=1e-6)


def test_checkpoint_of_another_run_is_ignored(small_log: DriveLog, tmp_path: Path) -> None:
    calibrate(small_log, tiny_config(), checkpoint_dir=tmp_path)
    events = []
    calibrate(
        small_log, tiny_config(seed=5), checkpoint_dir=tmp_path, resume=True, progress=events.append
    )
    assert min(e.step for e in events) == 0


def test_a_finished_run_is_reassessed_without_retraining(
    small_log: DriveLog, tmp_path: Path
) -> None:
    first = calibrate(small_log, tiny_config(), checkpoint_dir=tmp_path)
    events = []
    again = calibrate(
        small_log,
        tiny_config(quality_patches=8, ok_tolerance=(0.5, 5.0, 5.0), uncertainty_scale=2.0),
        checkpoint_dir=tmp_path,
        resume=True,
        progress=events.append,
    )
    # Set up at the checkpoint's last step, then straight to the assessment: not a single
    # training step ran again.
    assert [e.phase for e in events] == ["setup", "trained", "assess", "done"]
    assert events[0].step == events[0].steps
    lidar, cam = "lidar_top", "cam_front_left"
    assert again.sensors[lidar].translation == first.sensors[lidar].translation
    assert again.sensors[cam].rotation == first.sensors[cam].rotation
    u_first = first.sensors[cam].quality["uncertainty"]["translation_cm"]
    u_again = again.sensors[cam].quality["uncertainty"]["translation_cm"]
    assert u_again != u_first  # other probe patches, twice the scale
    # A setting that changes the optimization is another run.
    events.clear()
    calibrate(
        small_log,
        tiny_config(lr_calib_start=2e-3),
        checkpoint_dir=tmp_path,
        resume=True,
        progress=events.append,
    )
    assert events[0].step == 0


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ConfigError, match="epochs"):
        make_config("cpu", {"epochs": 0})
    with pytest.raises(ConfigError, match="no_such_field"):
        make_config("cpu", {"no_such_field": 1})
    with pytest.raises(ConfigError, match="preset"):
        make_config("fast")


def test_new_optimizer_fields_refuse_bad_values_by_name() -> None:
    for field, bad in (
        ("w_depth_scene", -0.1),
        ("w_line_of_sight", -1.0),
        ("lr_translation_scale", 0.0),
        ("lr_time_scale", -2.0),
        ("lidar_depth_delay_epochs", -1),
        ("lidar_nerfs", "nearest"),
        ("lidar_registration_loss", "chamfer"),
        ("lidar_teaches", "sometimes"),
    ):
        with pytest.raises(ConfigError, match=field):
            make_config("cpu", {field: bad})


def test_coarse_to_fine_schedule_must_fit_the_run() -> None:
    for bad in ((3, 3), (5, 2), (-1, 4), (2, 40)):
        with pytest.raises(ConfigError, match="coarse_to_fine_epochs"):
            make_config("cpu", {"coarse_to_fine_epochs": bad})
    assert make_config("cpu", {"coarse_to_fine_epochs": (1, 6)}).coarse_to_fine_epochs == (1, 6)
    with pytest.raises(ConfigError, match="coarse_to_fine_levels"):
        make_config("cpu", {"coarse_to_fine_levels": 0})


def test_coarse_to_fine_starts_from_the_levels_it_is_given(small_log: DriveLog) -> None:
    cfg = tiny_config(
        resolutions=(8, 16, 32, 64),
        epochs=3,
        coarse_to_fine_epochs=(1, 3),
        coarse_to_fine_levels=3,
    )
    cal = SoacCalibrator(small_log, cfg)
    assert cal.coarse_to_fine_alpha(0) == 3.0
    assert cal.coarse_to_fine_alpha(cfg.steps_per_epoch) == 3.0
    assert cal.coarse_to_fine_alpha(2 * cfg.steps_per_epoch) == 3.5
    assert cal.coarse_to_fine_alpha(3 * cfg.steps_per_epoch) == 4.0
    cal.set_coarse_to_fine(0)
    for r in cal.all_renderers():
        assert r.field.encoding.level_weights.tolist() == [1.0, 1.0, 1.0, 0.0]
    # More levels than the field has: all of them, from the start.
    wide = SoacCalibrator(small_log, cfg.model_copy(update={"coarse_to_fine_levels": 9}))
    assert wide.coarse_to_fine_alpha(0) == 4.0


@pytest.mark.parametrize("method", ["soac", "moisst"])
def test_coarse_to_fine_levels_join_on_schedule_and_are_all_on_after(
    small_log: DriveLog, method: str
) -> None:
    cfg = tiny_config(method=method, epochs=4, coarse_to_fine_epochs=(1, 3), quality=False)
    seen: dict[int, list[float]] = {}
    cal = (SoacCalibrator if method == "soac" else MoisstCalibrator)(small_log, cfg)
    step_of = cal.train_step

    def watch(step: int) -> dict[str, float]:
        seen[step] = cal.all_renderers()[0].field.encoding.level_weights.tolist()
        return step_of(step)

    cal.train_step = watch  # type: ignore[method-assign]
    run_stages(cal, assessment=False)
    per_epoch = cfg.steps_per_epoch
    assert seen[0] == seen[per_epoch] == [1.0, 0.0]
    assert 0.0 < seen[2 * per_epoch][1] < 1.0
    assert seen[3 * per_epoch] == [1.0, 1.0]
    for r in cal.all_renderers():
        assert r.field.encoding.level_weights.tolist() == [1.0, 1.0]


def test_the_gpu_preset_handles_the_lidar_as_the_cpu_preset_measured() -> None:
    cpu, gpu, paper = (make_config(p) for p in ("cpu", "gpu", "paper"))
    for name in (
        "lidar_teaches",
        "lidar_nerfs",
        "lidar_registration_loss",
        "lidar_seen_only",
        "w_lidar_scan",
        "polish_lidar_height_m",
    ):
        assert getattr(gpu, name) == getattr(cpu, name) != getattr(paper, name), name
    # Its own batch sizes and schedule stay its own.
    assert (gpu.lidar_rays, gpu.patch_size, gpu.epochs) == (4096, 15, 20)


def test_unknown_delay_sensor_is_refused(small_log: DriveLog) -> None:
    with pytest.raises(ValueError, match="delay_epochs"):
        calibrate(small_log, tiny_config(delay_epochs={"cam_back": 2}))


def test_each_correction_kind_gets_its_scaled_learning_rate(small_log: DriveLog) -> None:
    cfg = tiny_config(lr_translation_scale=3.0, lr_time_scale=0.5)
    cal = SoacCalibrator(small_log, cfg)
    cal.set_lr(0)
    lrs = {g["kind"]: g["lr"] for g in cal.calib_opt.param_groups}
    assert lrs == pytest.approx(
        {
            "rotation": cfg.lr_calib_start,
            "translation": 3.0 * cfg.lr_calib_start,
            "time": 0.5 * cfg.lr_calib_start,
        }
    )


def _nerfs(cal: SoacCalibrator) -> dict[str, dict[str, torch.Tensor]]:
    return {k: r.state_dict() for k, r in cal.renderers.items()}


def _differ(a: dict[str, dict[str, torch.Tensor]], b: dict[str, dict[str, torch.Tensor]]) -> bool:
    return any(not torch.equal(t, b[cid][name]) for cid in a for name, t in a[cid].items())


def _fields_after(
    log: DriveLog, lidar_prior_shift_m: float, depth_delay: int, **overrides: object
) -> dict:
    priors = dict(log.priors())
    p = priors["lidar_top"]
    priors["lidar_top"] = p.model_copy(
        update={"translation": [p.translation[0] + lidar_prior_shift_m, *p.translation[1:]]}
    )
    # Warm-up over the whole run: no registration, so the random draws of both runs match
    # and only the scene step can tell the two LiDAR priors apart.
    cfg = tiny_config(lidar_depth_delay_epochs=depth_delay, warmup_epochs=2, **overrides)
    cal = SoacCalibrator(log, cfg, priors)
    run_stages(cal, assessment=False)
    return _nerfs(cal)


def test_a_lidar_in_its_depth_delay_teaches_no_nerf(small_log: DriveLog) -> None:
    a = _fields_after(small_log, 0.0, depth_delay=5)
    b = _fields_after(small_log, 0.4, depth_delay=5)
    for cid in a:
        for name, t in a[cid].items():
            assert torch.equal(t, b[cid][name]), f"{cid}.{name}"
    # On the paper's schedule its depth trains them, so its prior shows in them.
    c = _fields_after(small_log, 0.0, depth_delay=0)
    d = _fields_after(small_log, 0.4, depth_delay=0)
    assert _differ(c, d)


def test_a_lidar_that_does_not_teach_leaves_the_nerfs_alone(small_log: DriveLog) -> None:
    a = _fields_after(small_log, 0.0, depth_delay=0, lidar_teaches=False)
    b = _fields_after(small_log, 0.4, depth_delay=0, lidar_teaches=False)
    for cid in a:
        for name, t in a[cid].items():
            assert torch.equal(t, b[cid][name]), f"{cid}.{name}"


def test_a_lidar_in_its_depth_delay_is_still_registered(small_log: DriveLog) -> None:
    result = calibrate(small_log, tiny_config(lidar_depth_delay_epochs=5))
    assert result.sensors["lidar_top"].change_from_prior.rotation_deg > 0


def test_line_of_sight_weight_reaches_the_nerfs(small_log: DriveLog) -> None:
    states = []
    for w in (0.0, 1.0):
        cal = SoacCalibrator(small_log, tiny_config(warmup_epochs=2, w_line_of_sight=w))
        run_stages(cal, assessment=False)
        states.append(_nerfs(cal))
    assert _differ(*states)


def test_a_finished_run_resumed_renders_as_it_ended(small_log: DriveLog, tmp_path: Path) -> None:
    # The proposal warm-up outlasts the run: it ends with sampling still half uniform.
    cfg = tiny_config(proposal_warmup_steps=12)
    renders = []
    for _ in range(2):
        cal = SoacCalibrator(small_log, cfg)
        run_stages(cal, RunControl(checkpoint_dir=tmp_path), resume=True, assessment=False)
        torch.manual_seed(0)
        o = torch.zeros(16, 3)
        d = torch.nn.functional.normalize(torch.randn(16, 3), dim=-1)
        with torch.no_grad():
            renders.append(cal.renderers[cal.reference](o, d, train=False).depth)
    assert torch.equal(renders[0], renders[1])


@pytest.mark.parametrize("cls", [SoacCalibrator, MoisstCalibrator])
def test_distortion_weight_reaches_the_nerfs_and_not_the_registration(
    small_log: DriveLog, cls: type
) -> None:
    states = []
    calib = []
    for w in (0.0, 0.5):
        # Warm-up only: the calibration stays at the priors, so only the fields can differ.
        cal = cls(small_log, tiny_config(warmup_epochs=2, w_distortion=w))
        run_stages(cal, assessment=False)
        states.append(_nerfs(cal) if cls is SoacCalibrator else {"nerf": cal.renderer.state_dict()})
        calib.append({k: v.detach().clone() for k, v in cal.calib.named_parameters()})
    assert _differ(*states)
    assert all(torch.equal(calib[0][k], calib[1][k]) for k in calib[0])


class _LidarPathRecorder(SoacCalibrator):
    """Records which NeRFs the LiDAR is rendered through, per step kind."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.through: dict[str, set[str]] = {"teach": set(), "register": set()}

    def _lidar_through(self, renderer: Any, grid: Any, lid: str, batch: Any, **kw: Any) -> Any:
        name = next(n for n, r in self.renderers.items() if r is renderer)
        kind = "register" if kw.get("register") else "teach"
        self.through[kind].add(name)
        return super()._lidar_through(renderer, grid, lid, batch, **kw)


def test_an_unshared_lidar_keeps_to_nerfs_no_camera_registers_against(
    small_log: DriveLog,
) -> None:
    cfg = tiny_config(lidar_nerfs="unshared")
    cal = _LidarPathRecorder(small_log, cfg)
    shared = {
        nid
        for (cid, nid), o in cal.pair_overlap.items()
        if cid != cal.reference and o >= cfg.min_pair_overlap
    }
    assert cal.reference in shared
    assert set(cal.lidar_nerfs) == set(cal.cameras) - shared
    run_stages(cal, assessment=False)
    assert cal.through["teach"] == set(cal.lidar_nerfs)
    assert cal.through["register"] <= set(cal.lidar_nerfs) and cal.through["register"]
    assert {t.name for t in cal.registration_targets("lidar_top")} == set(cal.lidar_nerfs)
    # The paper's schedule sends it through every NeRF.
    every = _LidarPathRecorder(small_log, tiny_config())
    run_stages(every, assessment=False)
    assert every.through["teach"] == set(every.cameras)


def test_a_registering_only_lidar_is_fitted_by_surface_through_every_nerf(
    small_log: DriveLog,
) -> None:
    cfg = tiny_config(lidar_teaches=False, lidar_registration_loss="surface", lidar_seen_only=True)
    cal = _LidarPathRecorder(small_log, cfg)
    before = cal.calib.estimate()["lidar_top"]
    run_stages(cal, assessment=False)
    assert cal.through["teach"] == set()
    assert cal.through["register"] == set(cal.cameras)
    after = cal.calib.estimate()["lidar_top"]
    assert after.rotation != before.rotation and after.translation != before.translation
    assert not cal.self_trained("lidar_top")
    assert cal.lidar_check() == ("surface", True)


@pytest.mark.parametrize("method", ["soac", "moisst"])
def test_the_lidar_scan_consistency_joins_its_registration(
    small_log: DriveLog, method: str
) -> None:
    events = []
    cfg = tiny_config(method=method, w_lidar_scan=1.0, lidar_scan_gap_frames=2, quality=False)
    calibrate(small_log, cfg, progress=events.append)
    scan = [e.losses["scan/lidar_top"] for e in events if "scan/lidar_top" in e.losses]
    assert scan and all(v > 0 for v in scan)
    # Off (the paper), no targets are built and no such term is logged.
    cal = SoacCalibrator(small_log, tiny_config())
    assert cal.scan_targets == {}
    assert "scan/lidar_top" not in cal.train_step(0)


def test_scan_consistency_settings_are_refused_by_name() -> None:
    for field, bad in (
        ("w_lidar_scan", -1.0),
        ("lidar_scan_gap_frames", 0),
        ("lidar_scan_gate_m", 0.0),
    ):
        with pytest.raises(ConfigError, match=field):
            make_config("cpu", {field: bad})


def test_a_lidar_kept_to_the_reference_nerf_is_registered_through_it_alone(
    small_log: DriveLog,
) -> None:
    cfg = tiny_config(
        lidar_nerfs="reference",
        lidar_teaches=False,
        lidar_registration_loss="surface",
        lidar_seen_only=True,
    )
    cal = _LidarPathRecorder(small_log, cfg)
    assert cal.lidar_nerfs == [cal.reference]
    run_stages(cal, assessment=False)
    assert cal.through == {"teach": set(), "register": {cal.reference}}
    assert [t.name for t in cal.registration_targets("lidar_top")] == [cal.reference]


def test_idle_nerfs_are_left_untrained_where_asked(small_log: DriveLog) -> None:
    cfg = tiny_config(lidar_nerfs="reference", lidar_teaches=False, train_idle_nerfs=False)
    cal = SoacCalibrator(small_log, cfg)
    used = {cal.reference} | {
        n for cid, nerfs in cal.camera_nerfs.items() if cid != cal.reference for n in nerfs
    }
    idle = set(cal.cameras) - used
    # The front diagonals share no view: only the reference's NeRF is registered against.
    assert idle and cal.trained_nerfs == [cal.reference]
    before = {k: [p.detach().clone() for p in r.parameters()] for k, r in cal.renderers.items()}
    run_stages(cal, assessment=False)
    for k, r in cal.renderers.items():
        same = all(torch.equal(a, b) for a, b in zip(before[k], r.parameters(), strict=True))
        assert same == (k in idle), k
    assert all(cal.own_target(c) is None for c in idle)
    assert cal.own_target(cal.reference) is not None
    # The paper trains every camera's NeRF.
    assert SoacCalibrator(small_log, tiny_config()).trained_nerfs == list(cal.cameras)
    assert make_config("cpu").train_idle_nerfs is False


def _copy_log(log: DriveLog, dest: Path) -> DriveLog:
    shutil.copytree(log.root, dest)
    return read_log(dest, time_bound_s=0.0)


def test_a_checkpoint_resumes_the_same_content_not_the_same_name(
    small_log: DriveLog, tmp_path: Path
) -> None:
    """The run key comes from the log's bytes: a copy elsewhere resumes, a log of the same
    name and priors with one image changed does not."""
    ckpt_dir = tmp_path / "ckpt"
    calibrate(small_log, tiny_config(), checkpoint_dir=ckpt_dir)
    copy = _copy_log(small_log, tmp_path / "copy")
    events: list = []
    calibrate(copy, tiny_config(), checkpoint_dir=ckpt_dir, resume=True, progress=events.append)
    assert events[0].step == events[0].steps  # resumed at the end

    other = _copy_log(small_log, tmp_path / "other")
    cam = other.reference
    image = other.sensor_dir(cam) / other.frames[cam][0].path
    pixels = np.asarray(Image.open(image).convert("RGB")).copy()
    pixels[0, 0] = 255 - pixels[0, 0]
    Image.fromarray(pixels).save(image)
    assert other.name == small_log.name and other.priors() == small_log.priors()
    events.clear()
    calibrate(other, tiny_config(), checkpoint_dir=ckpt_dir, resume=True, progress=events.append)
    assert events[0].step == 0


def test_a_corrupt_checkpoint_is_reported_and_the_run_starts_over(
    small_log: DriveLog, tmp_path: Path
) -> None:
    (tmp_path / CHECKPOINT_NAME).write_bytes(b"PK\x03\x04 not a checkpoint" * 10)
    events: list = []
    result = calibrate(
        small_log, tiny_config(quality=False), checkpoint_dir=tmp_path, resume=True,
        progress=events.append,
    )  # fmt: skip
    assert events[0].step == 0
    assert "not a readable checkpoint" in events[0].message and CHECKPOINT_NAME in events[0].message
    assert result.sensors
    # The run's own checkpoints replaced the damaged file.
    assert torch.load(tmp_path / CHECKPOINT_NAME, weights_only=True)["step"] > 0
