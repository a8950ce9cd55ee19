"""The quality probe's optimum over the reference NeRF draws a camera was polished against.

Where a camera's estimate is the mean of its polish's ends against several draws of the
reference NeRF (:mod:`soac.calib.draws`), a probe through one of them, the run's own, measures
how far that draw's end lies from what that NeRF prefers, not how far the mean lies from what
the draws prefer together; the draws' standard error already counts the first. So the offset
is measured as the estimate was made: the Gauss-Newton step of the probe's photometric
residuals summed over the kept draws' NeRFs, from the mean. Computed at the end of the polish,
the one time every draw's NeRF is at hand.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from soac.calib.dataset import sample_patches
from soac.calib.probes import Probe, camera_probe, optimum_step

if TYPE_CHECKING:
    from soac.calib.soac_method import SoacCalibrator
    from soac.calib.visibility import VisibilityGrid
    from soac.nerf.renderer import VolumeRenderer

DRAWN_PROBE_SEED_OFFSET = 7_654_323
"""The summed probe's patches, apart from the assessment's and the training's."""


def summed_probe_step(
    cal: SoacCalibrator,
    cid: str,
    nerfs: list[tuple[VolumeRenderer, VisibilityGrid]],
    kept: list[int],
) -> list[float] | None:
    """The step ``Δ`` (rotation vector rad, translation m, time s; six entries where the
    camera's time offset is not estimated) from camera ``cid``'s current pose to the
    optimum of ``cfg.quality_patches`` photometric patches rendered through each of the
    reference NeRF draws ``nerfs[k]``, ``k`` in ``kept``, in the reference's place, summed;
    ``None`` where no probe has data. Leaves the reference NeRF at the last draw: the caller
    restores it; the fields must be frozen."""
    cfg = cal.cfg
    ref = cal.reference
    cam = cal.cameras[cid]
    gen = torch.Generator().manual_seed(cfg.seed + DRAWN_PROBE_SEED_OFFSET)
    patches = sample_patches(cam, cfg.quality_patches, cfg.patch_size, gen)
    probes: list[Probe] = []
    for k in kept:
        cal.renderers[ref], cal.grids[ref] = nerfs[k]
        # Targets hold the renderer they were made with: made after the swap, each probe
        # renders through its draw.
        probes += [
            camera_probe(cal.calib, cam, t, patches, cfg.visibility_min_fraction)
            for t in cal.registration_targets(cid)
        ]
    step = optimum_step(probes, cal.calib.learns_time(cid))
    return None if step is None else [float(x) for x in step]
