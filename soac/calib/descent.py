"""One sensor registered alone against frozen NeRFs: what the multi-start, the registration
against the final fields and the assessment's restarts share.

A descent is Adam on one camera's corrections, its patches from a generator of its own and its
learning rates falling exponentially; inside :func:`frozen_and_unseen` the fields are frozen and
the torch generators are put back afterwards, so that a descent leaves the run's draws alone.
"""

from __future__ import annotations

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


def probe_loss(
    cal: SoacCalibrator, cid: str, probe: PatchBatch, usable: list[str]
) -> tuple[float, int]:
    with torch.no_grad():
        reg = cal.camera_registration(cid, probe, usable)
    return (float("inf"), 0) if reg is None else (float(reg.loss), int(reg.rays))


class RegistrationStopped(Exception):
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
    # As in training, a pose outside the trajectory is refused once, after the steps.
    with cal.trajectory.deferred_coverage():
        for _ in range(how.steps):
            if how.should_stop is not None and how.should_stop():
                raise RegistrationStopped
            patches = sample_patches(
                cal.cameras[cid], cfg.patches_per_camera, cfg.patch_size, how.gen
            )
            opt.zero_grad(set_to_none=True)
            reg = cal.camera_registration(cid, patches, how.usable, how.w_dssim)
            if reg is None:
                break
            reg.loss.backward()
            opt.step()
            decay.step()
    cal.trajectory.check_deferred()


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
