"""Volume rendering of rays through a proposal field and a radiance field."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from soac.nerf.sampler import Spacing, interlevel_loss, sample_pdf, uniform_bins
from soac.nerf.scenebox import SceneBox


@dataclass
class RenderOutput:
    rgb: torch.Tensor
    """``(R, 3)``"""
    depth: torch.Tensor
    """``(R,)`` expected distance along the unit direction, metres."""
    acc: torch.Tensor
    """``(R,)`` accumulated opacity."""
    weights: torch.Tensor
    """``(R, S)`` fine sample weights."""
    points: torch.Tensor
    """``(R, S, 3)`` fine sample positions in contracted space (detached)."""
    transmittance: torch.Tensor
    """``(R, S)`` transmittance before each fine sample (detached)."""
    interlevel: torch.Tensor
    """Scalar proposal loss."""


def _weights(sigma: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    delta = t[:, 1:] - t[:, :-1]
    alpha = 1.0 - torch.exp(-sigma * delta)
    trans = torch.cumprod(torch.cat([torch.ones_like(alpha[:, :1]), 1.0 - alpha + 1e-10], -1),
                          -1)[:, :-1]
    return alpha * trans, trans


class VolumeRenderer(nn.Module):
    """Renders rays ``(o, d)`` (``d`` unit length) through ``proposal`` then ``field``."""

    def __init__(self, field: nn.Module, proposal: nn.Module, box: SceneBox, spacing: Spacing,
                 proposal_samples: int, fine_samples: int) -> None:
        super().__init__()
        self.field = field
        self.proposal = proposal
        self.box = box
        self.spacing = spacing
        self.proposal_samples = proposal_samples
        self.fine_samples = fine_samples

    def forward(self, origins: torch.Tensor, dirs: torch.Tensor, train: bool = True,
                interlevel: bool = True) -> RenderOutput:
        """``train`` jitters the samples; ``interlevel`` computes the proposal loss."""
        if origins.shape != dirs.shape or origins.shape[-1] != 3 or origins.dim() != 2:
            raise ValueError(f"render: origins {tuple(origins.shape)} and dirs "
                             f"{tuple(dirs.shape)} must both be (R, 3)")
        r = origins.shape[0]
        dev = origins.device
        s_prop = uniform_bins(r, self.proposal_samples, train, dev)
        t_prop = self.spacing.to_t(s_prop)
        mid = 0.5 * (t_prop[:, 1:] + t_prop[:, :-1])
        x = self.box.contract(origins[:, None, :] + mid[..., None] * dirs[:, None, :])
        sigma_p = self.proposal(x.reshape(-1, 3)).view(r, -1)
        w_prop, _ = _weights(sigma_p, t_prop)

        s_fine = sample_pdf(s_prop, w_prop, self.fine_samples, train)
        t_fine = self.spacing.to_t(s_fine)
        mid = 0.5 * (t_fine[:, 1:] + t_fine[:, :-1])
        x = self.box.contract(origins[:, None, :] + mid[..., None] * dirs[:, None, :])
        sigma, rgb = self.field(x.reshape(-1, 3))
        sigma = sigma.view(r, -1)
        rgb = rgb.view(r, -1, 3)
        w, trans = _weights(sigma, t_fine)
        acc = w.sum(-1)
        color = (w[..., None] * rgb).sum(1)
        depth = (w * mid).sum(-1) / acc.clamp_min(1e-6)
        loss = (interlevel_loss(s_fine, w, s_prop, w_prop) if train and interlevel
                else torch.zeros((), device=dev))
        return RenderOutput(color, depth, acc, w, x.detach(), trans.detach(), loss)
