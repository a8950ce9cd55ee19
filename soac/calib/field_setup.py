"""How a run builds its NeRFs, schedules their training and scores a render of them, read from
the config and the scene box alone.

Kept apart from the calibrator (which holds the data and the calibration) so that a NeRF can
be trained where the calibrator is not: the reference NeRF draws train in a process of their
own (:mod:`soac.calib.draw_process`) exactly as the run's NeRFs do. Picklable for that reason.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from soac.calib.config import CalibConfig
from soac.calib.dataset import PatchBatch
from soac.nerf import losses
from soac.nerf.field import DensityField, RadianceField, make_encoding
from soac.nerf.renderer import RenderOutput, VolumeRenderer
from soac.nerf.sampler import Spacing
from soac.nerf.scenebox import SceneBox


def decayed_lr(start: float, end: float, step: int, total: int) -> float:
    """Exponential decay from ``start`` at step 0 to ``end`` at step ``total - 1``."""
    return start * (end / start) ** (step / max(total - 1, 1))


@dataclass(frozen=True)
class FieldSetup:
    cfg: CalibConfig
    box: SceneBox
    """The fields' inner box (around the trajectory)."""
    spacing: Spacing
    """How samples are spaced along a ray."""
    device: torch.device

    def make_renderer(self) -> VolumeRenderer:
        """A fresh NeRF (radiance field and proposal fields), from torch's global seed."""
        cfg = self.cfg
        aspect = self.box.half_extent
        field = RadianceField(
            make_encoding(cfg.encoding, cfg.resolutions, cfg.features, aspect), hidden=cfg.hidden
        )
        proposals = [
            DensityField(make_encoding("triplane", res, 4, aspect))
            for res in cfg.proposal_resolutions
        ]
        return VolumeRenderer(
            field, proposals, self.box, self.spacing, cfg.proposal_samples, cfg.fine_samples
        ).to(self.device)

    def optimizer(self, renderers: list[VolumeRenderer]) -> torch.optim.Optimizer:
        params = [p for r in renderers for p in r.parameters()]
        # Fused: on a CPU torch's default Adam steps each tensor in a Python loop (0.9 s of
        # 20 profiled bench steps against 0.2 s fused).
        return torch.optim.Adam(params, lr=self.cfg.lr_field, eps=1e-15, fused=True)

    def lr(self, step: int) -> float:
        """The fields' learning rate at ``step``: ``lr_field`` falling to a tenth."""
        cfg = self.cfg
        return decayed_lr(cfg.lr_field, cfg.lr_field * 0.1, step, cfg.total_steps)

    def coarse_to_fine_alpha(self, step: int | None) -> float:
        """How many encoding levels are on at ``step`` (``None``: after training, all)."""
        levels = float(len(self.cfg.resolutions))
        schedule = self.cfg.coarse_to_fine_epochs
        if schedule is None or step is None:
            return float("inf")
        start, end = schedule
        epoch = step / self.cfg.steps_per_epoch
        share = min(max((epoch - start) / (end - start), 0.0), 1.0)
        first = float(min(self.cfg.coarse_to_fine_levels, len(self.cfg.resolutions)))
        return first + share * (levels - first)

    def set_coarse_to_fine(self, step: int | None, renderers: list[VolumeRenderer]) -> None:
        """The encoding levels on at ``step`` in ``renderers``."""
        if self.cfg.coarse_to_fine_epochs is None:
            return  # every level stays as the encodings start: on
        alpha = self.coarse_to_fine_alpha(step)
        for r in renderers:
            encoding = r.field.encoding
            # A hash grid has its own level count: the share of levels on is what counts.
            scaled = 1.0 + (alpha - 1.0) * (encoding.levels - 1) / max(
                len(self.cfg.resolutions) - 1, 1
            )
            encoding.set_coarse_to_fine(scaled)

    def regularizer(self, out: RenderOutput) -> torch.Tensor:
        """What a camera batch adds to the NeRFs' own loss while they train: the proposal
        loss, and the distortion loss where it is on. Never in registration."""
        cfg = self.cfg
        reg = cfg.w_interlevel * out.interlevel
        if cfg.w_distortion > 0:
            reg = reg + cfg.w_distortion * losses.distortion(out.edges, out.weights)
        return reg

    def patch_loss(
        self,
        out: RenderOutput,
        batch: PatchBatch,
        valid: torch.Tensor | None = None,
        w_dssim: float | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Photometric + DSSIM + depth smoothness on a patch batch; returns (loss, L2), the
        L2 detached and left on the device (reading it is the caller's host sync).
        ``w_dssim`` replaces the config's DSSIM weight (the polish weighs it more)."""
        cfg = self.cfg
        w_dssim = cfg.w_dssim if w_dssim is None else w_dssim
        b, p = batch.v.shape[:2]
        valid = batch.valid if valid is None else valid
        l2 = losses.photometric(out.rgb, batch.rgb.reshape(-1, 3), valid.reshape(-1))
        ds = losses.dssim(out.rgb.view(b, p, p, 3), batch.rgb, valid)
        # On disparity in scene units: metric depth jumps by hundreds of metres at the
        # sky line and would swamp every other loss.
        disparity = cfg.unit_m / out.depth.clamp_min(cfg.near_m)
        sm = losses.depth_smoothness(disparity.view(b, p, p))
        return cfg.w_photo * l2 + w_dssim * ds + cfg.w_smooth * sm, l2.detach()
