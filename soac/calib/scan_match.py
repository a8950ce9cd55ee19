"""LiDAR scan-to-scan consistency: a LiDAR's own scans, placed by its calibration along the
reference trajectory, must describe one static scene.

Registered against camera NeRFs alone (Eq. 7), a LiDAR's translation along the street and
its time offset are nearly free: a street looks the same shifted along itself, and NeRFs
fitted to images hold their surfaces too loosely to resolve the few structures across it.
Two scans ``i`` and ``j`` are related by ``T_lidar_j⁻¹ · T_lidar_i`` with
``T_lidar = T_world_ref(t + δ) · T_ref_lidar`` (Eq. 1): where the vehicle turned between
them, a wrong extrinsic translation misplaces one scan against the other (hand-eye
geometry), and where its speed changed, so does a wrong time offset. The residual is the
point-to-plane distance of scan ``i``'s points to scan ``j``'s local planes, under a Cauchy
loss so that moving objects and unmatched points weigh little.

Translation along the axis the vehicle turns about (height, on a flat road) cancels in
``X⁻¹ A X`` and is not seen by this term, nor is a time offset at constant speed; the
NeRFs constrain those.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from soac.calib.dataset import LidarBatch, LidarData

NEIGHBOURS = 12
"""Nearest points a target's normal is fitted to."""
MAX_NEIGHBOURHOOD_M = 1.0
"""A target's neighbours must lie within this: farther, they span more than one surface."""
MAX_FLATNESS = 0.02
"""A target is planar when its smallest covariance eigenvalue is at most this share of the
sum: edges and corners have no one normal."""


@dataclass
class ScanTargets:
    """Per scan, a subset of its points with local plane normals, in the LiDAR frame."""

    points: torch.Tensor
    """``(F, K, 3)``"""
    normals: torch.Tensor
    """``(F, K, 3)`` unit normals."""
    valid: torch.Tensor
    """``(F, K)`` bool: a real, planar target (scans with fewer points are padded)."""


def build_targets(
    lidar: LidarData, per_scan: int, neighbours: int, gen: torch.Generator
) -> ScanTargets:
    """Targets for every scan of ``lidar``: ``per_scan`` points drawn from a pool four times
    larger, their normals from the ``neighbours`` nearest pool points (PCA)."""
    frames = len(lidar.t_rel)
    dev = lidar.points.device
    pts = torch.zeros(frames, per_scan, 3, device=dev)
    nrm = torch.zeros(frames, per_scan, 3, device=dev)
    valid = torch.zeros(frames, per_scan, dtype=torch.bool, device=dev)
    for f in range(frames):
        scan = lidar.points[lidar.frame == f]
        if scan.shape[0] <= neighbours:
            continue
        order = torch.randperm(scan.shape[0], generator=gen).to(dev)
        pool = scan[order[: 4 * per_scan]]
        tgt = pool[:per_scan]
        k = min(neighbours, pool.shape[0])
        near = torch.cdist(tgt, pool).topk(k, largest=False)
        nb = pool[near.indices]
        centred = nb - nb.mean(1, keepdim=True)
        evals, evecs = torch.linalg.eigh(centred.transpose(1, 2) @ centred)
        flat = evals[:, 0] <= MAX_FLATNESS * evals.sum(-1).clamp_min(1e-12)
        compact = near.values[:, -1] <= MAX_NEIGHBOURHOOD_M
        n = tgt.shape[0]
        pts[f, :n] = tgt
        nrm[f, :n] = evecs[..., 0]
        valid[f, :n] = flat & compact
    return ScanTargets(pts, nrm, valid)


def partner_frames(
    frame: torch.Tensor, frames: int, gap: int, gen: torch.Generator
) -> torch.Tensor:
    """``(R,)`` for each source frame ``(R,)``, another frame 1 to ``gap`` away (either
    side, flipped where one side runs out of scans)."""
    dev = frame.device
    g = gen.device
    k = torch.randint(1, gap + 1, frame.shape, generator=gen, device=g).to(dev)
    sign = torch.where(torch.rand(frame.shape, generator=gen, device=g).to(dev) < 0.5, -1, 1)
    j = frame + sign * k
    j = torch.where((j < 0) | (j >= frames), frame - sign * k, j)
    return j.clamp(0, frames - 1)


def in_partner_frame(poses: torch.Tensor, batch: LidarBatch, partner: torch.Tensor) -> torch.Tensor:
    """``(R, 3)`` ``batch``'s points moved into their partner scans' LiDAR frames by
    ``poses`` ``(F, 4, 4)`` (``T_world_lidar`` of every scan); gradients flow into it."""
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"poses must be (F, 4, 4), got {tuple(poses.shape)}")
    Ti, Tj = poses[batch.frame], poses[partner]
    world = (Ti[:, :3, :3] @ batch.points[..., None].to(Ti.dtype)).squeeze(-1) + Ti[:, :3, 3]
    return (Tj[:, :3, :3].transpose(1, 2) @ (world - Tj[:, :3, 3])[..., None]).squeeze(-1)


def associate(
    q: torch.Tensor, batch: LidarBatch, partner: torch.Tensor, targets: ScanTargets, gate_m: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Each point's nearest valid target in its partner scan: ``(R,)`` bool ``keep`` (one
    within ``gate_m``, and a partner that is another scan) and ``(R,)`` target index."""
    d2 = (q.detach()[:, None, :] - targets.points[partner].to(q.dtype)).pow(2).sum(-1)
    d2 = d2.masked_fill(~targets.valid[partner], float("inf"))
    best = d2.argmin(1)
    rows = torch.arange(q.shape[0], device=q.device)
    keep = (d2[rows, best] <= gate_m**2) & (partner != batch.frame)
    return keep, best


def point_to_plane(
    q: torch.Tensor,
    partner: torch.Tensor,
    keep: torch.Tensor,
    best: torch.Tensor,
    targets: ScanTargets,
) -> torch.Tensor:
    """``(K,)`` signed distances (m) of the kept points to their targets' planes."""
    j, b = partner[keep], best[keep]
    n = targets.normals[j, b].to(q.dtype)
    return ((q[keep] - targets.points[j, b].to(q.dtype)) * n).sum(-1)


def cauchy(r: torch.Tensor, scale_m: float) -> torch.Tensor:
    """The robust loss per residual: moving objects and unmatched points weigh little."""
    return torch.log1p((r / scale_m).pow(2))


def matched_distances(
    poses: torch.Tensor,
    batch: LidarBatch,
    partner: torch.Tensor,
    targets: ScanTargets,
    gate_m: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(K,)`` point-to-plane distances (m) of ``batch``'s points to their partner scans'
    nearest targets, matched at ``poses`` (``(F, 4, 4)`` ``T_world_lidar`` of every scan;
    gradients flow into it), and the ``(R,)`` bool of the ``K`` points matched within
    ``gate_m``."""
    q = in_partner_frame(poses, batch, partner)
    keep, best = associate(q, batch, partner, targets, gate_m)
    return point_to_plane(q, partner, keep, best, targets), keep


def plane_distances(
    q: torch.Tensor, partner: torch.Tensor, best: torch.Tensor, targets: ScanTargets
) -> torch.Tensor:
    """``(R,)`` signed distances (m) of every point to its target's plane, matched or not:
    the fixed-shape form of :func:`point_to_plane`, which the caller masks."""
    n = targets.normals[partner, best].to(q.dtype)
    return ((q - targets.points[partner, best].to(q.dtype)) * n).sum(-1)


def scan_consistency(
    poses: torch.Tensor,
    batch: LidarBatch,
    partner: torch.Tensor,
    targets: ScanTargets,
    gate_m: float,
    scale_m: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean Cauchy loss of the point-to-plane distances of the points matched within
    ``gate_m`` (:func:`matched_distances`; 0 where none is), and how many were matched, a
    0-d tensor. Computed over every point and masked, so that nothing is read back to the
    host within a step."""
    q = in_partner_frame(poses, batch, partner)
    keep, best = associate(q, batch, partner, targets, gate_m)
    m = keep.to(q.dtype)
    used = m.sum()
    loss = (cauchy(plane_distances(q, partner, best, targets), scale_m) * m).sum()
    return loss / used.clamp_min(1.0), used
