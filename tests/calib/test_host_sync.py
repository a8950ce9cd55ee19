"""Training and registration steps read nothing back to the host, so a GPU runs them without
waiting."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import pytest
import torch

from soac.calib.dataset import sample_lidar, sample_patches
from soac.calib.descent import Descent, descend, frozen_and_unseen, registered_cameras
from soac.calib.reference_draws import DrawInputs, field_step
from soac.calib.soac_method import SoacCalibrator
from soac.calib.trainer import Calibrator
from soac.calib.visibility import VisibilityGrid
from soac.log import DriveLog
from soac.pipeline import calibrator_for, run_stages
from tests.calib.conftest import tiny_config
from tests.host_sync import HostSyncError, host_syncs, no_host_sync, sites


def _reads(x: torch.Tensor) -> None:
    float(x[0])
    int(x[0])
    x.tolist()
    x.sum().item()
    if x.any():
        pass


def _data_shaped(x: torch.Tensor) -> None:
    x[x > 0]
    x.nonzero()
    torch.unique(x)
    torch.where(x > 0)


@pytest.mark.parametrize("calls", [_reads, _data_shaped])
def test_the_checker_fails_on_each_kind_of_sync(calls: object) -> None:
    x = torch.ones(4)
    with pytest.raises(HostSyncError) as err, no_host_sync("tests") as seen:
        calls(x)  # type: ignore[operator]
    kinds = {s.split(" at ")[0] for s in seen}
    if calls is _reads:
        assert kinds == {"__float__", "__int__", "tolist", "item", "__bool__"}
    else:
        assert kinds == {"boolean mask in __getitem__", "nonzero", "unique", "where(condition)"}
    assert "test_host_sync.py" in str(err.value)


def test_the_checker_passes_device_side_work_and_other_packages_reads() -> None:
    x = torch.ones(4)
    with no_host_sync("tests") as seen:
        y = torch.where(x > 0, x, 0.0) * 2
        torch.optim.Adam([torch.nn.Parameter(y)], foreach=True).step()  # reads its step
    assert seen == []


def _nerf_steps(log: DriveLog, device: str, check: Callable[[], Any]) -> None:
    """Three training steps of a fresh reference NeRF on ``device``, each inside
    ``check()`` (the patches drawn before it, as the draws' loop draws them); then that it
    trained: the weights moved and the grid marked what the camera saw."""
    cal = SoacCalibrator(log, tiny_config(quality=False, device=device))
    inputs = DrawInputs.of(cal)
    field_setup, camera = inputs.field_setup, inputs.camera
    renderer = field_setup.make_renderer()
    before = [p.detach().clone() for p in renderer.parameters()]
    opt = field_setup.optimizer([renderer])
    grid = VisibilityGrid(field_setup.cfg.visibility_resolution, field_setup.device)
    gen = torch.Generator().manual_seed(0)
    for step in range(3):
        patches = sample_patches(camera, field_setup.cfg.patches_per_camera, 4, gen)
        # The first step is the steady state's too: nothing is read on first use.
        with check():
            field_step(field_setup, renderer, opt, grid, inputs.poses, camera, patches, step)
    assert any(not torch.equal(a, p) for a, p in zip(before, renderer.parameters(), strict=True))
    assert 0.0 < grid.filled < 1.0


def test_a_nerf_training_step_makes_no_host_sync(small_log: DriveLog) -> None:
    _nerf_steps(small_log, "cpu", no_host_sync)


@contextmanager
def _cuda_sync_errors() -> Iterator[None]:
    """The device's own check: under sync debug mode "error" any synchronising call raises."""
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        yield
    finally:
        torch.cuda.set_sync_debug_mode("default")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_on_cuda_a_nerf_training_step_makes_no_host_sync(small_log: DriveLog) -> None:
    _nerf_steps(small_log, "cuda", _cuda_sync_errors)


LIDAR_BY_SURFACE_AND_SCANS = {
    "lidar_teaches": False,
    "lidar_nerfs": "reference",
    "lidar_registration_loss": "surface",
    "lidar_seen_only": True,
    "w_lidar_scan": 10.0,
    "lidar_scan_gap_frames": 3,
}


def _trained(log: DriveLog, method: str, lidar: str) -> Calibrator:
    """A tiny run trained to its end, every sensor past its delay and calibrating."""
    overrides = LIDAR_BY_SURFACE_AND_SCANS if lidar == "surface-and-scans" else {}
    cfg = tiny_config(quality=False, method=method, **overrides)
    cal = calibrator_for(log, cfg)
    run_stages(cal, assessment=False)
    assert all(d <= cal.epoch_of(cal.step - 1) for d in cal.delays.values()), cal.delays
    return cal


@pytest.mark.parametrize(
    ("method", "lidar"),
    [("soac", "teaching"), ("soac", "surface-and-scans"), ("moisst", "surface-and-scans")],
)
def test_a_training_step_makes_no_host_sync(small_log: DriveLog, method: str, lidar: str) -> None:
    cal = _trained(small_log, method, lidar)
    step = cal.step - 1  # the last epoch's
    cal.prepare_step(step)
    # Drawing the batches is part of the step: the run's generator draws them.
    with no_host_sync("soac") as seen, cal.trajectory.deferred_coverage():
        losses = cal.train_step(step)
    assert seen == []
    if method == "soac":
        assert any(k.startswith("reg/lidar_top") for k in losses), losses
    if lidar == "surface-and-scans":
        assert "scan/lidar_top" in losses, losses


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_on_cuda_a_soac_training_step_makes_no_host_sync(small_log: DriveLog) -> None:
    overrides = {**LIDAR_BY_SURFACE_AND_SCANS, "device": "cuda"}
    cal = calibrator_for(small_log, tiny_config(quality=False, **overrides))
    run_stages(cal, assessment=False)
    step = cal.step - 1
    cal.prepare_step(step)
    with _cuda_sync_errors(), cal.trajectory.deferred_coverage():
        cal.train_step(step)


def test_a_registration_step_against_the_frozen_fields_makes_no_host_sync(
    small_log: DriveLog,
) -> None:
    cal = _trained(small_log, "soac", "surface-and-scans")
    assert isinstance(cal, SoacCalibrator)
    usable = cal.usable_nerfs(cal.cfg.epochs - 1)
    cid = registered_cameras(cal, usable)[0]
    before = cal.calib.estimate()[cid]
    gen = torch.Generator().manual_seed(0)
    for steps in (2, 5):
        how = Descent.over_the_run(cal.cfg, usable, gen, None, steps=steps)
        with frozen_and_unseen(cal), host_syncs() as calls:
            descend(cal, cid, how)
        # One read per descent, however many steps: the trajectory's coverage, after them.
        assert len(calls) == 1 and sites(calls) == {"__bool__ in trajectory.py (check_deferred)"}
    assert cal.calib.estimate()[cid] != before


def test_a_term_with_no_ray_in_seen_space_is_zero_not_skipped(small_log: DriveLog) -> None:
    cal = _trained(small_log, "soac", "surface-and-scans")
    assert isinstance(cal, SoacCalibrator)
    usable = cal.usable_nerfs(cal.cfg.epochs - 1)
    cid = registered_cameras(cal, usable)[0]
    patches = sample_patches(cal.cameras[cid], 4, 4, torch.Generator().manual_seed(0))
    lidar = next(iter(cal.lidars))
    batch = sample_lidar(cal.lidars[lidar], 64, torch.Generator().manual_seed(0))
    seen_before = {k: g.state() for k, g in cal.grids.items()}
    with torch.no_grad():
        reg = cal.camera_registration(cid, patches, usable)
        ld = cal.lidar_registration(lidar, batch, usable, torch.Generator().manual_seed(1))
    assert reg is not None and float(reg.loss) > 0 and int(reg.rays) > 0
    assert (
        ld is not None and float(ld.terms[f"reg/{lidar}@{cal.reference}"]) > 0 and int(ld.rays) >= 8
    )
    for g in cal.grids.values():
        g.reset()  # nothing seen: every ray falls outside seen space
    with torch.no_grad():
        reg = cal.camera_registration(cid, patches, usable)
        ld = cal.lidar_registration(lidar, batch, usable, torch.Generator().manual_seed(1))
    assert reg is not None and float(reg.loss) == 0.0 and int(reg.rays) == 0
    assert ld is not None and float(ld.terms[f"reg/{lidar}@{cal.reference}"]) == 0.0
    assert int(ld.rays) == 0
    for k, g in cal.grids.items():
        g.load(seen_before[k])
