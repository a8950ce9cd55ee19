"""Volume rendering of rays through a proposal field and a radiance field."""

from __future__ import annotations

from collections.abc import Callable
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
    distances: torch.Tensor
    """``(R, S)`` metres along each ray of the fine samples' midpoints (detached)."""
    edges: torch.Tensor
    """``(R, S + 1)`` the fine samples' interval edges in the sampler's normalised spacing
    ``[0, 1]`` (detached)."""


def guide_half_width(range_m: torch.Tensor) -> torch.Tensor:
    """Half-width (metres) of the band around each measured range ``(R,)`` that guided
    sampling covers: 5% of the range, between 0.3 m and 2 m (LiDAR noise and beam width grow
    with range)."""
    return (0.05 * range_m).clamp(0.3, 2.0)


def surface_width(range_m: torch.Tensor) -> torch.Tensor:
    """Width (metres) of the Gaussian that decides whether rendering weight lies at a
    measured range ``(R,)``: half the guided band, so the band's samples cover it."""
    return 0.5 * guide_half_width(range_m)


def _weights(sigma: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    delta = t[:, 1:] - t[:, :-1]
    alpha = 1.0 - torch.exp(-sigma * delta)
    trans = torch.cumprod(torch.cat([torch.ones_like(alpha[:, :1]), 1.0 - alpha + 1e-10], -1), -1)[
        :, :-1
    ]
    return alpha * trans, trans


class VolumeRenderer(nn.Module):
    """Renders rays ``(o, d)`` (``d`` unit length) through proposal stages then ``field``.

    Each proposal stage is a cheap density field; its weights decide where the next stage
    samples, so the radiance field is evaluated at few, well-placed points.
    """

    def __init__(
        self,
        field: nn.Module,
        proposals: list[nn.Module],
        box: SceneBox,
        spacing: Spacing,
        proposal_samples: tuple[int, ...],
        fine_samples: int,
    ) -> None:
        super().__init__()
        if len(proposals) != len(proposal_samples):
            raise ValueError("one proposal field per proposal stage")
        self.field = field
        self.proposals = nn.ModuleList(proposals)
        self.box = box
        self.spacing = spacing
        self.proposal_samples = proposal_samples
        self.fine_samples = fine_samples
        self.anneal = 1.0
        """Power on proposal weights when sampling; the trainer ramps it from 0 to 1."""

    def _points(
        self, origins: torch.Tensor, dirs: torch.Tensor, t: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        mid = 0.5 * (t[:, 1:] + t[:, :-1])
        return self.box.contract(origins[:, None, :] + mid[..., None] * dirs[:, None, :]), mid

    def forward(
        self,
        origins: torch.Tensor,
        dirs: torch.Tensor,
        train: bool = True,
        interlevel: bool = True,
        guide_m: torch.Tensor | None = None,
        guide_samples: int = 8,
        seen: Callable[[torch.Tensor], torch.Tensor] | None = None,
        ray_mask: torch.Tensor | None = None,
    ) -> RenderOutput:
        """``train`` jitters the samples; ``interlevel`` computes the proposal loss.

        ``guide_m`` (``(R,)``, LiDAR ranges) adds ``guide_samples`` samples around each
        ray's measured range: LiDAR-guided sampling. Without it, a field whose proposals
        have not yet found a surface never samples it, and the depth loss can only pull
        density towards the samples it has, near the sensor.

        ``seen`` maps ``(N, 3)`` contracted points to ``(N,)`` bool; density is zero where it
        is False. A ray from another sensor crosses space its camera never saw (behind and
        above it) where the density is whatever the initialisation left, enough to hide
        the surface the ray measured.

        ``ray_mask`` (``(R,)`` bool) keeps the proposal loss to the rays a caller's loss
        uses: a mask rather than a selection of rays keeps every shape fixed, so nothing is
        read back to the host.
        """
        if origins.shape != dirs.shape or origins.shape[-1] != 3 or origins.dim() != 2:
            raise ValueError(
                f"render: origins {tuple(origins.shape)} and dirs "
                f"{tuple(dirs.shape)} must both be (R, 3)"
            )
        r = origins.shape[0]
        dev = origins.device
        s_bins = uniform_bins(r, self.proposal_samples[0], train, dev)
        history: list[tuple[torch.Tensor, torch.Tensor]] = []
        for k, proposal in enumerate(self.proposals):
            if k > 0:
                s_bins = sample_pdf(
                    s_bins, history[-1][1], self.proposal_samples[k], train, self.anneal
                )
            x, _ = self._points(origins, dirs, self.spacing.to_t(s_bins))
            sigma_p = proposal(x.reshape(-1, 3)).view(r, -1)
            if seen is not None:
                sigma_p = sigma_p * seen(x.reshape(-1, 3)).view(r, -1).to(sigma_p.dtype)
            w_prop, _ = _weights(sigma_p, self.spacing.to_t(s_bins))
            history.append((s_bins, w_prop))

        s_fine = sample_pdf(s_bins, history[-1][1], self.fine_samples, train, self.anneal)
        if guide_m is not None:
            span = torch.linspace(-1.0, 1.0, guide_samples + 1, device=dev)
            half = guide_half_width(guide_m)
            t_g = guide_m.detach()[:, None] + span[None] * half[:, None]
            s_g = self.spacing.to_s(t_g)
            s_fine = torch.sort(torch.cat([s_fine, s_g], dim=-1), dim=-1).values
        t_fine = self.spacing.to_t(s_fine)
        x, mid = self._points(origins, dirs, t_fine)
        sigma, rgb = self.field(x.reshape(-1, 3))
        sigma = sigma.view(r, -1)
        if seen is not None:
            sigma = sigma * seen(x.reshape(-1, 3)).view(r, -1).to(sigma.dtype)
        rgb = rgb.view(r, -1, 3)
        w, trans = _weights(sigma, t_fine)
        acc = w.sum(-1)
        color = (w[..., None] * rgb).sum(1)
        depth = (w * mid).sum(-1) / acc.clamp_min(1e-6)
        loss = torch.zeros((), device=dev)
        if train and interlevel:
            for s_p, w_p in history:
                loss = loss + interlevel_loss(s_fine, w, s_p, w_p, ray_mask)
        return RenderOutput(
            color, depth, acc, w, x.detach(), trans.detach(), loss, mid.detach(), s_fine.detach()
        )
