"""Losses: photometric L2, patch DSSIM, LiDAR depth L1, depth smoothness (RegNeRF),
distortion (Mip-NeRF 360)."""

from __future__ import annotations

import torch
import torch.nn.functional as F

_C1 = 0.01**2
_C2 = 0.03**2


def photometric(
    pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor | None = None
) -> torch.Tensor:
    """Mean squared error over ``(R, 3)`` colours, counting only ``valid`` rays."""
    err = ((pred - target) ** 2).sum(-1)
    if valid is None:
        return err.mean() / 3.0
    v = valid.to(err.dtype)
    return (err * v).sum() / (3.0 * v.sum().clamp_min(1.0))


def dssim(
    pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor | None = None
) -> torch.Tensor:
    """Structural dissimilarity ``(1 - SSIM) / 2`` of ``(B, P, P, 3)`` patches (3x3 windows).

    Patches with any invalid pixel are left out: SSIM statistics over masked pixels would
    compare the rendered scene with whatever the mask hides.
    """
    if pred.dim() != 4 or pred.shape != target.shape:
        raise ValueError(f"dssim: expected two (B, P, P, 3) tensors, got {tuple(pred.shape)}")
    x = pred.permute(0, 3, 1, 2)
    y = target.permute(0, 3, 1, 2)
    mu_x = F.avg_pool2d(x, 3, 1)
    mu_y = F.avg_pool2d(y, 3, 1)
    sxx = F.avg_pool2d(x * x, 3, 1) - mu_x**2
    syy = F.avg_pool2d(y * y, 3, 1) - mu_y**2
    sxy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    ssim = ((2 * mu_x * mu_y + _C1) * (2 * sxy + _C2)) / (
        (mu_x**2 + mu_y**2 + _C1) * (sxx + syy + _C2)
    )
    per_patch = ((1.0 - ssim) / 2.0).mean(dim=(1, 2, 3))
    if valid is None:
        return per_patch.mean()
    keep = valid.reshape(valid.shape[0], -1).all(-1).to(per_patch.dtype)
    return (per_patch * keep).sum() / keep.sum().clamp_min(1.0)


def masked_mean(values: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Mean of ``(R,)`` ``values`` over the rays ``mask`` ``(R,)`` keeps (all where
    ``None``; 0 where it keeps none). A mask, not a selection: the shapes stay those of the
    batch, so nothing is read back to the host."""
    if mask is None:
        return values.mean() if values.numel() else values.sum()
    m = mask.to(values.dtype)
    return (values * m).sum() / m.sum().clamp_min(1.0)


def depth_l1(
    pred: torch.Tensor,
    target: torch.Tensor,
    scale_m: float = 1.0,
    mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """Mean absolute depth error in units of ``scale_m`` over the rays ``mask`` keeps."""
    return masked_mean((pred - target).abs(), mask) / scale_m


def depth_smoothness(depth: torch.Tensor) -> torch.Tensor:
    """RegNeRF's smoothness of ``(B, P, P)`` rendered depth patches."""
    dx = depth[:, :, 1:] - depth[:, :, :-1]
    dy = depth[:, 1:, :] - depth[:, :-1, :]
    return (dx**2).mean() + (dy**2).mean()


def line_of_sight(
    weights: torch.Tensor,
    distances: torch.Tensor,
    target: torch.Tensor,
    margin: torch.Tensor,
    mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """Urban Radiance Fields' line-of-sight loss on ``(R, S)`` LiDAR-ray weights.

    The expected depth alone is satisfied by a fog whose mean lies at the measured range;
    this asks for no weight in the free space before ``target - margin`` (``(R,)`` metres)
    and for all of it within ``margin`` of the range: a surface. Averaged over the rays
    ``mask`` keeps.
    """
    t = target[:, None]
    m = margin[:, None]
    empty = (weights * (distances < t - m)).pow(2).sum(-1)
    near = (weights * ((distances - t).abs() <= m)).sum(-1)
    return masked_mean(empty + (1.0 - near).pow(2), mask)


def surface_hit(
    weights: torch.Tensor, distances: torch.Tensor, target: torch.Tensor, width: torch.Tensor
) -> torch.Tensor:
    """``(R,)`` share of each LiDAR ray's rendering weight ``(R, S)`` (at ``distances``
    ``(R, S)`` metres) that lies at its measured range ``(R,)``, under a Gaussian of
    ``width`` ``(R,)`` metres."""
    z = (distances - target[:, None]) / width[:, None]
    return (weights * torch.exp(-0.5 * z**2)).sum(-1)


def surface_miss(
    weights: torch.Tensor,
    distances: torch.Tensor,
    target: torch.Tensor,
    width: torch.Tensor,
    mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """Mean over the rays ``mask`` keeps of one minus :func:`surface_hit`.

    For registering a LiDAR against a NeRF it did not teach: a NeRF fitted to images alone
    has half-transparent surfaces with density behind them, so its expected depth is metres
    long and its L1 to the range has no minimum at the true pose. Whether the measured
    point falls on a surface the NeRF holds does: on the bench log every 1 to 3 degree or
    10 to 30 cm (across the street and in height) move away from the truth lowered it.
    """
    return masked_mean(1.0 - surface_hit(weights, distances, target, width), mask)


def distortion(edges: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Mip-NeRF 360's distortion loss, the mean over rays of ``(R, S)`` ``weights`` on
    intervals with ``(R, S + 1)`` ``edges`` (normalised spacing).

    ``sum_ij w_i w_j |m_i - m_j| + sum_i w_i^2 (e_i+1 - e_i) / 3`` is smallest when a ray's
    weight sits in one short interval: a surface, not a half-transparent fog spread in
    depth, which looks right from the views it was fitted to and wrong from any other.
    """
    if weights.dim() != 2 or edges.shape != (weights.shape[0], weights.shape[1] + 1):
        raise ValueError(
            f"distortion: weights {tuple(weights.shape)} must be (R, S) and edges "
            f"{tuple(edges.shape)} (R, S + 1)"
        )
    if weights.numel() == 0:
        return weights.sum()
    mid = 0.5 * (edges[:, 1:] + edges[:, :-1])
    width = edges[:, 1:] - edges[:, :-1]
    inter = weights[:, :, None] * weights[:, None, :] * (mid[:, :, None] - mid[:, None, :]).abs()
    return (inter.sum((1, 2)) + (weights**2 * width).sum(-1) / 3.0).mean()
