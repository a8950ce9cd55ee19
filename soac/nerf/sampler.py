"""Samples along rays (model component): a proposal stage, then importance sampling.

Positions along a ray are spaced linearly up to ``unit_m`` and in disparity beyond, so that
near structure, which constrains the calibration most, gets most samples while far
buildings and the sky still get some. The proposal field's weights pick where the radiance
field is evaluated, as in nerfacto, keeping the expensive samples per ray low.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch


@dataclass(frozen=True)
class Spacing:
    near_m: float
    far_m: float
    unit_m: float
    _ends: tuple[float, float] = field(init=False, repr=False, compare=False)

    def _f(self, t: torch.Tensor | float) -> torch.Tensor:
        t = torch.as_tensor(t, dtype=torch.float32) / self.unit_m
        return torch.where(t < 1.0, t, 2.0 - 1.0 / t)

    def __post_init__(self) -> None:
        # The near and far ends in the warped spacing (float32, as every sample is), as
        # Python floats computed once: a step then reads no tensor back to the host.
        ends = (float(self._f(self.near_m)), float(self._f(self.far_m)))
        object.__setattr__(self, "_ends", ends)

    def to_s(self, t: torch.Tensor) -> torch.Tensor:
        """Metres along the ray to ``s`` in [0, 1] (inverse of :meth:`to_t`)."""
        f0, f1 = self._ends
        u = (t / self.unit_m).clamp_min(1e-6)
        f = torch.where(u < 1.0, u, 2.0 - 1.0 / u)
        return ((f - f0) / (f1 - f0)).clamp(0.0, 1.0)

    def to_t(self, s: torch.Tensor) -> torch.Tensor:
        """``s`` in [0, 1] to metres along the ray."""
        f0, f1 = self._ends
        f = s * (f1 - f0) + f0
        return torch.where(f < 1.0, f, 1.0 / (2.0 - f).clamp_min(1e-6)) * self.unit_m


def uniform_bins(n_rays: int, n: int, train: bool, device: torch.device) -> torch.Tensor:
    """``(R, n + 1)`` bin edges in ``s``, jittered (one offset per ray) while training."""
    edges = torch.linspace(0.0, 1.0, n + 1, device=device).expand(n_rays, n + 1)
    if not train:
        return edges.contiguous()
    jitter = (torch.rand(n_rays, 1, device=device) - 0.5) / n
    inner = (edges[:, 1:-1] + jitter).clamp(0.0, 1.0)
    return torch.cat([edges[:, :1], inner, edges[:, -1:]], dim=1)


def sample_pdf(
    bins: torch.Tensor,
    weights: torch.Tensor,
    n: int,
    train: bool,
    anneal: float = 1.0,
    uniform_mix: float = 0.02,
) -> torch.Tensor:
    """``(R, n + 1)`` new bin edges drawn from the histogram ``(bins, weights)``.

    Args:
        bins: ``(R, N + 1)`` sorted edges.
        weights: ``(R, N)`` non-negative.
        anneal: weights are raised to this power (0 gives uniform sampling): early in
            training the proposal has not learned where surfaces are, and sampling only
            where it guesses locks the radiance field out of the rest of the ray.
        uniform_mix: share of the samples' probability spread uniformly over ``s``, so no
            part of a ray is ever left unsampled.
    """
    w = weights.detach().clamp_min(0) ** anneal + 1e-6
    pdf = w / w.sum(-1, keepdim=True)
    width = (bins[:, 1:] - bins[:, :-1]).detach()
    pdf = (1.0 - uniform_mix) * pdf + uniform_mix * width / width.sum(-1, keepdim=True)
    cdf = torch.cat([torch.zeros_like(pdf[:, :1]), torch.cumsum(pdf, -1)], -1).clamp(max=1.0)
    r = bins.shape[0]
    if train:
        u = (
            torch.arange(n + 1, device=bins.device) + torch.rand(r, 1, device=bins.device) * 0.999
        ) / (n + 1)
    else:
        u = torch.linspace(0.0, 1.0, n + 1, device=bins.device).expand(r, n + 1)
    u = u.contiguous()
    idx = torch.searchsorted(cdf.contiguous(), u, right=True)
    below = (idx - 1).clamp(0, cdf.shape[-1] - 1)
    above = idx.clamp(0, cdf.shape[-1] - 1)
    c0 = torch.gather(cdf, 1, below)
    c1 = torch.gather(cdf, 1, above)
    b0 = torch.gather(bins, 1, below)
    b1 = torch.gather(bins, 1, above)
    denom = torch.where(c1 - c0 < 1e-8, torch.ones_like(c0), c1 - c0)
    s = b0 + (u - c0) / denom * (b1 - b0)
    s = torch.sort(s.detach(), dim=-1).values
    return torch.cat([bins[:, :1], s[:, 1:-1], bins[:, -1:]], dim=1).detach()


def outer_weights(t0: torch.Tensor, t1: torch.Tensor, w1: torch.Tensor) -> torch.Tensor:
    """For each bin of ``t0``, the total of ``w1`` over the bins of ``t1`` that overlap it."""
    cw = torch.cat([torch.zeros_like(w1[:, :1]), torch.cumsum(w1, -1)], -1)
    lo = torch.searchsorted(t1[:, :-1].contiguous(), t0[:, :-1].contiguous(), right=True) - 1
    lo = lo.clamp(0, w1.shape[-1] - 1)
    hi = torch.searchsorted(t1[:, 1:].contiguous(), t0[:, 1:].contiguous(), right=True)
    hi = hi.clamp(0, w1.shape[-1] - 1)
    return torch.gather(cw[:, 1:], 1, hi) - torch.gather(cw[:, :-1], 1, lo)


def interlevel_loss(
    s_fine: torch.Tensor,
    w_fine: torch.Tensor,
    s_prop: torch.Tensor,
    w_prop: torch.Tensor,
    mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """mip-NeRF 360's proposal loss: the proposal must bound the fine weights from above;
    averaged over the rays ``mask`` ``(R,)`` keeps (all where ``None``)."""
    bound = outer_weights(s_fine, s_prop, w_prop)
    w = w_fine.detach()
    per_ray = ((w - bound).clamp_min(0) ** 2 / (w + 1e-7)).sum(-1)
    if mask is None:
        return per_ray.mean()
    m = mask.to(per_ray.dtype)
    return (per_ray * m).sum() / m.sum().clamp_min(1.0)
