"""Basin hopping for cameras: is there a clearly better registration minimum a metre away?

A camera registered photometrically against another camera's NeRF (Eq. 4, 5) descends into
the minimum nearest its prior. Where the view they share has little parallax or repeats
itself, a second minimum sits about a metre away behind a barrier, and a prior 0.5 m off per
axis can fall on its side. Once the NeRFs are trained, each camera is registered again from
starts a set distance from its estimate along the reference camera's horizontal axes, the
fields frozen; a start that ends with a clearly lower loss on fixed probe patches replaces the
estimate, and training continues from there.

Its patches come from its own generator and the torch generators' states (CPU, and CUDA where
the run is on it) are restored after it, so a hop that finds nothing leaves the run exactly as
it would have been without it.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from soac.calib.dataset import PatchBatch, sample_patches
from soac.calib.progress import StopCallback

if TYPE_CHECKING:
    from soac.calib.config import CalibConfig
    from soac.calib.soac_method import SoacCalibrator

HOP_SEED_OFFSET = 7919
MIN_RAY_SHARE = 0.5
"""A start's end counts only if at least this share of the estimate's probe rays still fall
in seen space: a pose that sees less can fit what it sees better."""
DIRECTIONS = tuple(
    (round(math.cos(math.radians(a)), 6), round(math.sin(math.radians(a)), 6))
    for a in range(0, 360, 45)
)
"""Unit directions ``(x, z)`` in the reference camera's (OpenCV) horizontal plane, every
45°: a camera settled in a wrong minimum is often off along both (its rotation making up
for part of it); y is height, which the ground fixes."""


@dataclass(frozen=True)
class Hop:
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


def probe_loss(
    cal: SoacCalibrator, cid: str, probe: PatchBatch, usable: list[str]
) -> tuple[float, int]:
    with torch.no_grad():
        reg = cal.camera_registration(cid, probe, usable)
    return (float("inf"), 0) if reg is None else (float(reg.loss), reg.rays)


class HopStopped(Exception):
    """``should_stop`` asked to stop in the middle of a descent."""


def snapshot(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.named_parameters()}


@dataclass(frozen=True)
class Descent:
    """How a camera is registered alone from a start, the fields frozen."""

    lr: dict[str, float]
    """Adam's learning rate per correction kind (``rotation``, ``translation``, ``time``)."""
    usable: list[str]
    """The NeRFs it may register against."""
    gen: torch.Generator
    """Draws its patches."""
    should_stop: StopCallback | None
    steps: int
    decay_to: float
    """The learning rates fall exponentially to this share of ``lr`` over the steps."""
    w_dssim: float | None = None
    """DSSIM weight of its loss; ``None``: the run's."""

    @classmethod
    def over_the_run(
        cls,
        cfg: CalibConfig,
        usable: list[str],
        gen: torch.Generator,
        should_stop: StopCallback | None,
        steps: int,
    ) -> Descent:
        """From the run's first calibration learning rates (enough to come back a metre)
        to its last, each correction kind at its scale."""
        lr = {
            "rotation": cfg.lr_calib_start,
            "translation": cfg.lr_calib_start * cfg.lr_translation_scale,
            "time": cfg.lr_calib_start * cfg.lr_time_scale,
        }
        return cls(lr, usable, gen, should_stop, steps, cfg.lr_calib_end / cfg.lr_calib_start)


def registered_cameras(cal: SoacCalibrator, usable: list[str]) -> list[str]:
    """The non-reference cameras with a NeRF among ``usable`` to register against."""
    return [
        cid
        for cid in cal.cameras
        if cid != cal.reference and any(n in usable for n in cal.camera_nerfs[cid])
    ]


def descend(cal: SoacCalibrator, cid: str, how: Descent) -> None:
    """``how.steps`` registration steps of camera ``cid`` alone from where it is."""
    cfg = cal.cfg
    opt = torch.optim.Adam(
        [
            {"params": params, "lr": how.lr[kind]}
            for kind, params in cal.calib.parameter_groups([cid]).items()
            if params
        ]
    )
    decay = torch.optim.lr_scheduler.ExponentialLR(opt, how.decay_to ** (1 / max(how.steps, 1)))
    for _ in range(how.steps):
        if how.should_stop is not None and how.should_stop():
            raise HopStopped
        patches = sample_patches(cal.cameras[cid], cfg.patches_per_camera, cfg.patch_size, how.gen)
        opt.zero_grad(set_to_none=True)
        reg = cal.camera_registration(cid, patches, how.usable, how.w_dssim)
        if reg is None:
            return
        reg.loss.backward()
        opt.step()
        decay.step()


def starts(distances_m: tuple[float, ...]) -> list[tuple[float, float]]:
    """Offsets ``(x, z)`` (metres) in the reference camera's horizontal plane: every
    distance in each of :data:`DIRECTIONS`."""
    return [(d * ux, d * uz) for d in distances_m for ux, uz in DIRECTIONS]


def descend_from(
    cal: SoacCalibrator,
    cid: str,
    t_start: torch.Tensor,
    offset: tuple[float, float],
    how: Descent,
) -> None:
    """Camera ``cid``'s translation set to ``t_start`` ``(3,)`` moved by ``offset`` along
    the reference camera's x and z, then :func:`descend` from there."""
    target = t_start.clone()
    target[0] += offset[0]
    target[2] += offset[1]
    cal.calib.set_translation(cid, target)
    descend(cal, cid, how)


def _hop_camera(
    cal: SoacCalibrator,
    cid: str,
    epoch: int,
    lr: dict[str, float],
    usable: list[str],
    gen: torch.Generator,
    should_stop: StopCallback | None,
) -> Hop | None:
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
    return Hop(cid, epoch, best[1], base, best[0], 100 * float(moved.norm()))


@contextmanager
def frozen_and_unseen(cal: SoacCalibrator) -> Iterator[None]:
    """The fields frozen inside, and the torch generators (CPU, and CUDA where the run is
    on it) as they were before, afterwards: what runs inside leaves the run's draws alone."""
    torch_state = torch.get_rng_state()
    cuda_state = torch.cuda.get_rng_state_all() if cal.device.type == "cuda" else None
    cal._set_fields_trainable(False)
    try:
        yield
    finally:
        torch.set_rng_state(torch_state)
        if cuda_state is not None:
            torch.cuda.set_rng_state_all(cuda_state)
        cal._set_fields_trainable(True)


def basin_hop(
    cal: SoacCalibrator, epoch: int, should_stop: StopCallback | None = None
) -> list[Hop] | None:
    """Hop every non-reference camera that has a NeRF to register against; returns the
    hops taken (the others leave the camera, and the run, as they were), or ``None`` when
    ``should_stop`` interrupted it, with the calibration and its optimizer as they were
    before it began (a resume runs it again, the same way)."""
    usable = cal.usable_nerfs(epoch)
    gen = torch.Generator().manual_seed(cal.cfg.seed + HOP_SEED_OFFSET + epoch)
    calib_state = copy.deepcopy(cal.calib.state_dict())
    opt_state = copy.deepcopy(cal.calib_opt.state_dict())
    lr = {g["kind"]: g["lr"] for g in cal.calib_opt.param_groups}
    hops: list[Hop] = []
    try:
        with frozen_and_unseen(cal):
            for cid in registered_cameras(cal, usable):
                hop = _hop_camera(cal, cid, epoch, lr, usable, gen, should_stop)
                if hop is not None:
                    hops.append(hop)
    except HopStopped:
        cal.calib.load_state_dict(calib_state)
        cal.calib_opt.load_state_dict(opt_state)
        return None
    return hops
