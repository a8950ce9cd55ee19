"""LiDAR scan-to-scan consistency: targets, partners, and a loss whose minimum is the
extrinsic that places every scan in one scene."""

from __future__ import annotations

import math

import pytest
import torch

from soac.calib.dataset import LidarBatch, LidarData
from soac.calib.scan_match import build_targets, partner_frames, scan_consistency
from soac.geometry.se3 import make_transform, rotvec_to_rotmat


def _room(n: int, gen: torch.Generator) -> torch.Tensor:
    """``(3n, 3)`` world points on a floor and two walls (x = 6, y = 4) of a corner."""
    u = torch.rand(n, 2, generator=gen)
    floor = torch.stack([u[:, 0] * 12 - 6, u[:, 1] * 8 - 4, torch.zeros(n)], -1)
    u = torch.rand(n, 2, generator=gen)
    wall_x = torch.stack([torch.full((n,), 6.0), u[:, 0] * 8 - 4, u[:, 1] * 3], -1)
    u = torch.rand(n, 2, generator=gen)
    wall_y = torch.stack([u[:, 0] * 12 - 6, torch.full((n,), 4.0), u[:, 1] * 3], -1)
    return torch.cat([floor, wall_x, wall_y])


def _vehicle(frames: int) -> torch.Tensor:
    """``(F, 4, 4)`` body poses turning 30° while driving 2 m."""
    out = []
    for k in range(frames):
        s = k / max(frames - 1, 1)
        R = rotvec_to_rotmat(torch.tensor([0.0, 0.0, math.radians(30.0) * s]))
        out.append(make_transform(R, torch.tensor([2.0 * s - 1.0, 0.5 * s, 0.0])))
    return torch.stack(out)


TRUE_X = make_transform(
    rotvec_to_rotmat(torch.tensor([0.0, 0.0, 0.2])), torch.tensor([0.3, -0.2, 1.5])
)
"""The LiDAR in the body frame."""


def _lidar(frames: int = 4, n: int = 1500) -> tuple[LidarData, torch.Tensor]:
    """Scans of the room taken by a LiDAR at :data:`TRUE_X` on the turning vehicle."""
    gen = torch.Generator().manual_seed(0)
    world = _room(n, gen)
    body = _vehicle(frames)
    pts, idx = [], []
    for k in range(frames):
        T = body[k] @ TRUE_X
        local = (world - T[:3, 3]) @ T[:3, :3]
        pts.append(local + 0.002 * torch.randn(local.shape, generator=gen))
        idx.append(torch.full((local.shape[0],), k))
    data = LidarData("lidar", torch.cat(pts), torch.cat(idx), torch.arange(frames) * 0.1)
    return data, body


def test_targets_carry_the_normal_of_the_plane_they_lie_on() -> None:
    data, _ = _lidar(frames=1)
    t = build_targets(data, 256, 12, torch.Generator().manual_seed(1))
    assert t.points.shape == (1, 256, 3) and t.normals.shape == (1, 256, 3)
    # Sparse corners and edges are left out; most of the room is plane.
    assert float(t.valid.float().mean()) > 0.6
    # Valid targets' normals are the room's three, seen in the LiDAR frame (but for a few
    # whose neighbourhood just reaches round an edge).
    axes = torch.eye(3) @ TRUE_X[:3, :3]  # rows: world axes in the LiDAR frame
    n = t.normals[0][t.valid[0]]
    best = (n @ axes.T).abs().max(-1).values
    assert float((best > 0.99).float().mean()) > 0.95


def test_a_scan_with_too_few_points_has_no_targets() -> None:
    data = LidarData("l", torch.randn(5, 3), torch.zeros(5, dtype=torch.int64), torch.zeros(1))
    assert not build_targets(data, 64, 12, torch.Generator()).valid.any()


def test_partners_are_other_frames_within_the_gap() -> None:
    gen = torch.Generator().manual_seed(3)
    frame = torch.randint(0, 10, (2000,), generator=gen)
    j = partner_frames(frame, 10, 3, gen)
    assert bool(((j >= 0) & (j < 10)).all())
    gap = (j - frame).abs()
    assert bool(((gap >= 1) & (gap <= 3)).all())
    assert set(gap.tolist()) == {1, 2, 3}


def _loss(data: LidarData, body: torch.Tensor, X: torch.Tensor) -> tuple[torch.Tensor, int]:
    targets = build_targets(data, 512, 12, torch.Generator().manual_seed(1))
    gen = torch.Generator().manual_seed(2)
    idx = torch.randint(data.points.shape[0], (800,), generator=gen)
    batch = LidarBatch(data.frame[idx], data.points[idx])
    partner = partner_frames(batch.frame, len(data.t_rel), 3, gen)
    return scan_consistency(body @ X, batch, partner, targets, 1.0, 0.05)


def test_the_true_extrinsic_makes_the_scans_agree() -> None:
    data, body = _lidar()
    at_truth, used = _loss(data, body, TRUE_X)
    assert used > 400
    for shift in ([0.3, 0.0, 0.0], [0.0, 0.3, 0.0]):
        off = TRUE_X.clone()
        off[:3, 3] += torch.tensor(shift)
        assert float(_loss(data, body, off)[0]) > 3 * float(at_truth)


def test_descending_the_loss_recovers_a_horizontal_translation() -> None:
    data, body = _lidar()
    delta = torch.tensor([0.25, -0.2, 0.0], requires_grad=True)
    opt = torch.optim.Adam([delta], lr=0.02)
    for _ in range(150):
        X = TRUE_X.clone()
        X[:3, 3] = X[:3, 3] + delta
        loss, _ = _loss(data, body, X)
        opt.zero_grad()
        loss.backward()
        opt.step()
    # Height lies along the axis the vehicle turned about: the term does not see it.
    assert float(delta.detach()[:2].norm()) < 0.01


def test_poses_of_the_wrong_shape_are_refused() -> None:
    data, body = _lidar(frames=2)
    targets = build_targets(data, 64, 12, torch.Generator())
    batch = LidarBatch(data.frame[:4], data.points[:4])
    with pytest.raises(ValueError, match="poses"):
        scan_consistency(body[0], batch, batch.frame, targets, 1.0, 0.05)
