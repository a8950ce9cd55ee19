"""The multi-start, once during training: is there a clearly better registration minimum a
metre away from a camera's estimate? (A basin hop; its settings are the config's ``hop_*``.)

A camera registered photometrically against another camera's NeRF (Eq. 4, 5) descends into
the minimum nearest its prior. Where the view they share has little parallax or repeats
itself, a second minimum sits about a metre away behind a barrier, and a prior 0.5 m off per
axis can fall on its side. Once the NeRFs are trained, each camera is registered again from
starts a set distance from its estimate along the reference camera's horizontal axes, the
fields frozen; a start that ends with a clearly lower loss on fixed probe patches replaces the
estimate, and training continues from there.

Its patches come from its own generator and the torch generators' states (CPU, and CUDA where
the run is on it) are restored after it, so a multi-start that finds nothing leaves the run
exactly as it would have been without it.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from soac.calib.dataset import sample_patches
from soac.calib.descent import (
    MIN_RAY_SHARE,
    Descent,
    RegistrationStopped,
    descend_from,
    frozen_and_unseen,
    probe_loss,
    registered_cameras,
    snapshot,
    starts,
)
from soac.calib.progress import StopCallback

if TYPE_CHECKING:
    from soac.calib.soac_method import SoacCalibrator

MULTISTART_SEED_OFFSET = 7919


@dataclass(frozen=True)
class Move:
    """A camera the multi-start moved to a clearly better minimum."""

    camera: str
    epoch: int
    offset_m: tuple[float, float]
    """Where the start that won lay from the estimate, along the reference camera's x and
    z (metres)."""
    loss_before: float
    loss_after: float
    moved_cm: float
    """How far the camera's translation moved, start's descent included."""

    def describe(self) -> str:
        return (
            f"moved {self.moved_cm:.0f} cm after epoch {self.epoch + 1} to a clearly better "
            f"registration minimum (loss {self.loss_before:.4g} → {self.loss_after:.4g}), "
            f"found from a start {self.offset_m[0]:+.2f} m / {self.offset_m[1]:+.2f} m along "
            "the reference camera's x / z: the first minimum it settled in was not the best "
            "nearby"
        )


def _move_camera(
    cal: SoacCalibrator,
    cid: str,
    epoch: int,
    lr: dict[str, float],
    usable: list[str],
    gen: torch.Generator,
    should_stop: StopCallback | None,
) -> Move | None:
    cfg = cal.cfg
    corr = cal.calib.corrections[cid]
    start = snapshot(corr)
    probe = sample_patches(cal.cameras[cid], cfg.hop_probe_patches, cfg.patch_size, gen)
    base, base_rays = probe_loss(cal, cid, probe, usable)
    if base_rays == 0:
        return None
    t_start = cal.calib.extrinsic(cid)[:3, 3].detach().clone()
    # load_state_dict copies in place: the calibration optimizer keeps its parameters.
    restore = corr.load_state_dict

    best: tuple[float, tuple[float, float], dict[str, torch.Tensor]] | None = None
    how = Descent(lr, usable, gen, should_stop, cfg.hop_steps, 1.0)
    for offset in starts(cfg.hop_distances_m):
        restore(start)
        descend_from(cal, cid, t_start, offset, how)
        loss, rays = probe_loss(cal, cid, probe, usable)
        if rays >= MIN_RAY_SHARE * base_rays and (best is None or loss < best[0]):
            best = (loss, offset, snapshot(corr))
    if best is None or best[0] >= (1.0 - cfg.hop_min_gain) * base:
        restore(start)
        return None
    restore(best[2])
    # The optimizer's moments belong to the old minimum's slope.
    for p in corr.parameters():
        cal.calib_opt.state.pop(p, None)
    moved = cal.calib.extrinsic(cid)[:3, 3].detach() - t_start
    return Move(cid, epoch, best[1], base, best[0], 100 * float(moved.norm()))


def multistart(
    cal: SoacCalibrator, epoch: int, should_stop: StopCallback | None = None
) -> list[Move] | None:
    """Start every non-reference camera that has a NeRF to register against again from
    around its estimate; returns the moves made (the others leave the camera, and the
    run, as they were), or ``None`` when ``should_stop`` interrupted it, with the
    calibration and its optimizer as they were before it began (a resume runs it again,
    the same way)."""
    usable = cal.usable_nerfs(epoch)
    gen = torch.Generator().manual_seed(cal.cfg.seed + MULTISTART_SEED_OFFSET + epoch)
    calib_state = copy.deepcopy(cal.calib.state_dict())
    opt_state = copy.deepcopy(cal.calib_opt.state_dict())
    lr = {g["kind"]: g["lr"] for g in cal.calib_opt.param_groups}
    moves: list[Move] = []
    try:
        with frozen_and_unseen(cal):
            for cid in registered_cameras(cal, usable):
                move = _move_camera(cal, cid, epoch, lr, usable, gen, should_stop)
                if move is not None:
                    moves.append(move)
    except RegistrationStopped:
        cal.calib.load_state_dict(calib_state)
        cal.calib_opt.load_state_dict(opt_state)
        return None
    return moves
