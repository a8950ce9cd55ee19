"""Restarts: does the registration loss localise a camera's estimate at the metre scale?

The probe's curvature (:mod:`soac.calib.probes`) describes the minimum the estimate sits in,
not whether it is the right one: cameras metres off can report a small σ. So, once trained,
each non-reference camera is registered again, the NeRFs frozen, from the basin hop's starts
around its estimate (:func:`soac.calib.descent.starts`), its learning rates falling from the run's
first to its last, and each end's loss is compared with the estimate's on the same fixed probe
patches.

Reading the mean loss over ``n`` patches as a likelihood with the patches as independent
units, an end whose loss ``L`` satisfies ``n (L - L0) / L0 <= k²`` lies inside the ``k``σ
region of the estimate's (``k`` = ``quality_restart_sigmas``): a *rival*. Its distance ``d``
from the estimate says one standard deviation is at least ``d / k``, stated for the quality
probe's patches as the rest of the uncertainty is: times ``sqrt(n / quality_patches)``. A
rival among the farthest starts means the loss does not rise over that distance at all: the
estimate is *not localised*, and what the data say about its error is no more than how far it
moved from the prior plus how far the prior may be off. Whether an end is a rival is decided
on the restarts' own patches, the coarser test.

The calibration and the torch generators are as they were afterwards.
"""

from __future__ import annotations

import copy
import math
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
from soac.calib.progress import CalibrationStopped, StopCallback
from soac.calibration import pose_difference
from soac.trust.schema import Spread
from soac.trust.verdict import per_group

if TYPE_CHECKING:
    from soac.calib.soac_method import SoacCalibrator

RESTART_SEED_OFFSET = 4_242_421


@dataclass(frozen=True)
class Restarts:
    distances_m: tuple[float, ...]
    """How far from the estimate the starts lay."""
    starts: int
    """Starts whose end saw enough of the probe to compare (:data:`MIN_RAY_SHARE`)."""
    rivals: int
    """Of those, the ends inside the estimate's ``sigmas`` region (or that fit better)."""
    far_rivals: int
    """Rivals among the starts at the largest distance."""
    farthest: Spread
    """Per group, the farthest rival's distance from the estimate; zero without rivals."""
    sigmas: float
    patches: int
    """Probe patches each end was compared on (``quality_restart_patches``)."""
    quality_patches: int
    """Patches of the quality probe whose scale :attr:`spread` is stated for."""
    loss: float
    """The estimate's loss on the probe patches."""
    best_loss: float
    best_cm: float
    """The best end's loss, and how far from the estimate it lies."""

    @property
    def spread(self) -> Spread:
        """Per group, :attr:`farthest` divided by ``sigmas`` and stated for the quality
        probe's patch count (times ``sqrt(patches / quality_patches)``): a lower bound on
        one standard deviation; zero without rivals."""
        per_sigma = math.sqrt(self.patches / self.quality_patches) / self.sigmas
        return per_group(lambda v: v * per_sigma, self.farthest)

    @property
    def localised(self) -> bool:
        return self.far_rivals == 0

    def describe(self) -> str:
        away = "-".join(f"{d:g}" for d in self.distances_m) + " m away"
        if self.rivals == 0:
            return (
                f"each of {self.starts} restarts {away} ended outside the estimate's "
                f"{self.sigmas:g}σ loss region or back at it (loss {self.loss:.4g})"
            )
        cm = self.farthest.translation_cm or 0.0
        deg = self.farthest.rotation_deg or 0.0
        cm1, deg1 = self.spread.translation_cm or 0.0, self.spread.rotation_deg or 0.0
        return (
            f"{self.rivals} of {self.starts} restarts {away} ended inside the estimate's "
            f"{self.sigmas:g}σ loss region on {self.patches} patches, {self.far_rivals} of "
            f"them from {self.distances_m[-1]:g} m; the farthest {cm:.0f} cm and {deg:.2g}° "
            f"from it (best loss {self.best_loss:.4g} {self.best_cm:.0f} cm away, estimate "
            f"{self.loss:.4g}), which the uncertainty includes as "
            f"{cm1:.2g} cm and {deg1:.2g}° at 1σ on the quality probe's patches"
        )


def is_rival(loss: float, base: float, patches: int, sigmas: float) -> bool:
    """Whether an end's probe ``loss`` lies within ``sigmas`` of the estimate's ``base``,
    the mean over ``patches`` patches read as a likelihood (patches independent)."""
    return patches * (loss - base) / base <= sigmas**2


def restart_spread(
    cal: SoacCalibrator, cid: str, should_stop: StopCallback | None = None
) -> Restarts | None:
    """The :class:`Restarts` of camera ``cid``; ``None`` when it has no NeRF to register
    against or the config asks for no restarts. ``should_stop`` is asked before every
    step; a ``True`` raises :class:`soac.calib.progress.CalibrationStopped` with the run as
    it was."""
    cfg = cal.cfg
    distances = tuple(sorted(cfg.quality_restart_distances_m))
    usable = cal.usable_nerfs(cfg.epochs - 1)
    # The reference camera is not among them: it is never registered.
    if not distances or cid not in registered_cameras(cal, usable):
        return None
    sigmas = cfg.quality_restart_sigmas
    gen = torch.Generator().manual_seed(cfg.seed + RESTART_SEED_OFFSET)
    calib_state = copy.deepcopy(cal.calib.state_dict())
    corr = cal.calib.corrections[cid]
    start = snapshot(corr)
    here = cal.calib.estimate()[cid]
    n = cfg.quality_restart_patches
    probe = sample_patches(cal.cameras[cid], n, cfg.patch_size, gen)
    how = Descent.over_the_run(cfg, usable, gen, should_stop, cfg.quality_restart_steps)
    try:
        with frozen_and_unseen(cal):
            base, base_rays = probe_loss(cal, cid, probe, usable)
            if base_rays == 0:
                return None
            t_start = cal.calib.extrinsic(cid)[:3, 3].detach().clone()
            counted, rivals, far_rivals = 0, 0, 0
            far = [0.0, 0.0, 0.0]
            best = (math.inf, 0.0)
            for dist, offset in ((d, o) for d in distances for o in starts((d,))):
                corr.load_state_dict(start)
                descend_from(cal, cid, t_start, offset, how)
                loss, rays = probe_loss(cal, cid, probe, usable)
                if rays < MIN_RAY_SHARE * base_rays:
                    continue
                counted += 1
                rot, tr, dt = pose_difference(cal.calib.estimate()[cid], here)
                if loss < best[0]:
                    best = (loss, 100 * tr)
                if is_rival(loss, base, n, sigmas):
                    rivals += 1
                    far_rivals += dist == distances[-1]
                    far = [max(far[0], rot), max(far[1], 100 * tr), max(far[2], 1e3 * dt)]
    except RegistrationStopped:
        raise CalibrationStopped(cal.step) from None
    finally:
        cal.calib.load_state_dict(calib_state)
    if counted == 0:
        return None
    with_time = cal.calib.learns_time(cid)
    return Restarts(
        distances_m=distances,
        starts=counted,
        rivals=rivals,
        far_rivals=far_rivals,
        farthest=Spread(
            rotation_deg=far[0], translation_cm=far[1], time_ms=far[2] if with_time else None
        ),
        sigmas=sigmas,
        patches=n,
        quality_patches=cfg.quality_patches,
        loss=base,
        best_loss=best[0],
        best_cm=best[1],
    )
