"""A NeRF's training step reads nothing back to the host, so a GPU runs it without waiting."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import pytest
import torch

from soac.calib.dataset import sample_patches
from soac.calib.reference_draws import DrawInputs, field_step
from soac.calib.soac_method import SoacCalibrator
from soac.calib.visibility import VisibilityGrid
from soac.log import DriveLog
from soac.pipeline import run_stages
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


#: What a SOAC training step still reads back to the host, each with why; the list may only
#: shrink (docs/optimizer.md, "Host synchronisation").
SOAC_STEP_SYNCS = {
    # A LiDAR's rays outside its NeRF's seen space are dropped, and too few skip it.
    "__int__ in soac_method.py (_lidar_through)",
    "boolean mask in __getitem__ in soac_method.py (_lidar_through)",
    # A NeRF no patch ray of the camera crossed in seen space adds no term.
    "__int__ in soac_method.py (camera_registration)",
    # Scan points without a target within the gate are dropped, and counted.
    "boolean mask in __getitem__ in scan_match.py (point_to_plane)",
    "__int__ in scan_match.py (scan_consistency)",
}

LIDAR_BY_SURFACE_AND_SCANS = {
    "lidar_teaches": False,
    "lidar_nerfs": "reference",
    "lidar_registration_loss": "surface",
    "lidar_seen_only": True,
    "w_lidar_scan": 10.0,
    "lidar_scan_gap_frames": 3,
}


@pytest.mark.parametrize("lidar", ["teaching", "surface-and-scans"])
def test_a_soac_step_makes_no_host_sync_but_the_known_ones(small_log: DriveLog, lidar: str) -> None:
    overrides = LIDAR_BY_SURFACE_AND_SCANS if lidar == "surface-and-scans" else {}
    cal = SoacCalibrator(small_log, tiny_config(quality=False, **overrides))
    run_stages(cal, assessment=False)
    step = cal.step - 1  # the last epoch's: every sensor past its delay, calibrating
    assert all(d <= cal.epoch_of(step) for d in cal.delays.values()), cal.delays
    cal.prepare_step(step)
    with host_syncs() as calls, cal.trajectory.deferred_coverage():
        losses = cal.train_step(step)
    assert any(k.startswith("reg/lidar_top") for k in losses), losses
    found = sites(calls)
    assert found <= SOAC_STEP_SYNCS, sorted(found - SOAC_STEP_SYNCS)
    if lidar == "surface-and-scans":
        # Every path runs here: a sync removed is struck off the list.
        assert found == SOAC_STEP_SYNCS, sorted(SOAC_STEP_SYNCS - found)
