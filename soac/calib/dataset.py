"""The drive log in memory, in the form the optimizer draws its mini-batches from.

Images are area-downscaled once and held as float tensors; each camera gets a map of unit
ray directions per pixel in its own frame (lens distortion undone here, once); LiDAR points
are held with their frame index so any mix of frames can be drawn in one batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from soac.geometry.camera import Pinhole, undistort_normalized
from soac.log.drivelog import DriveLog
from soac.log.poses import pinhole
from soac.log.schema import CameraSensor

LIDAR_MIN_RANGE_M = 1.0
LIDAR_MAX_RANGE_M = 80.0


@dataclass
class CameraData:
    id: str
    pinhole: Pinhole
    images: torch.Tensor
    """``(N, H, W, 3)`` float in [0, 1]."""
    valid: torch.Tensor
    """``(N, H, W)`` bool: False where the log's mask says ignore."""
    directions: torch.Tensor
    """``(H, W, 3)`` unit ray directions in the camera frame."""
    t_rel: torch.Tensor
    """``(N,)`` stamps in trajectory seconds (sensor clock)."""


@dataclass
class LidarData:
    id: str
    points: torch.Tensor
    """``(M, 3)`` points in the LiDAR frame."""
    frame: torch.Tensor
    """``(M,)`` frame index of each point."""
    t_rel: torch.Tensor
    """``(N,)`` stamps in trajectory seconds."""

    @property
    def ranges(self) -> torch.Tensor:
        return self.points.norm(dim=-1)


def _camera_directions(sensor: CameraSensor, cam: Pinhole, downscale: int) -> torch.Tensor:
    uv = cam.pixel_grid(torch.float64)
    k = sensor.intrinsics
    # Pixel centres of the downscaled image in full-resolution pixel coordinates.
    u = (uv[..., 0] + 0.5) * downscale - 0.5
    v = (uv[..., 1] + 0.5) * downscale - 0.5
    x = (u - k.cx) / k.fx
    y = (v - k.cy) / k.fy
    if sensor.distortion is not None:
        x, y = undistort_normalized(x, y, sensor.distortion.coeffs)
    d = torch.stack([x, y, torch.ones_like(x)], dim=-1)
    return F.normalize(d, dim=-1).to(torch.float32)


def load_camera(log: DriveLog, sensor_id: str, downscale: int, device: torch.device) -> CameraData:
    sensor = log.camera(sensor_id)
    full = pinhole(sensor)
    cam = full.scaled(1.0 / downscale) if downscale > 1 else full
    cam = Pinhole(
        cam.fx, cam.fy, cam.cx, cam.cy, sensor.width // downscale, sensor.height // downscale
    )
    images, valid = [], []
    for k in range(len(log.frames[sensor_id])):
        img = torch.from_numpy(log.load_image(sensor_id, k).copy()).float() / 255.0
        mask = log.load_mask(sensor_id, k)
        ok = torch.ones(img.shape[:2]) if mask is None else torch.from_numpy(~mask).float()
        if downscale > 1:
            h, w = cam.height * downscale, cam.width * downscale
            img = F.avg_pool2d(img[:h, :w].permute(2, 0, 1)[None], downscale)[0].permute(1, 2, 0)
            # A downscaled pixel is usable only if all of its source pixels are.
            ok = -F.max_pool2d(-ok[:h, :w][None, None], downscale)[0, 0]
        images.append(img)
        valid.append(ok > 0.5)
    t_us = np.array([f.t_us for f in log.frames[sensor_id]], dtype=np.int64)
    return CameraData(
        id=sensor_id,
        pinhole=cam,
        images=torch.stack(images).to(device),
        valid=torch.stack(valid).to(device),
        directions=_camera_directions(sensor, cam, downscale).to(device),
        t_rel=log.trajectory.time_s(t_us).to(device=device, dtype=torch.float32),
    )


def load_lidar(log: DriveLog, sensor_id: str, device: torch.device) -> LidarData:
    pts, idx = [], []
    for k in range(len(log.frames[sensor_id])):
        p = torch.from_numpy(log.load_points(sensor_id, k)[:, :3])
        r = p.norm(dim=-1)
        p = p[(r > LIDAR_MIN_RANGE_M) & (r < LIDAR_MAX_RANGE_M)]
        pts.append(p)
        idx.append(torch.full((p.shape[0],), k, dtype=torch.int64))
    t_us = np.array([f.t_us for f in log.frames[sensor_id]], dtype=np.int64)
    return LidarData(
        sensor_id,
        torch.cat(pts).to(device),
        torch.cat(idx).to(device),
        log.trajectory.time_s(t_us).to(device=device, dtype=torch.float32),
    )


@dataclass
class PatchBatch:
    frame: torch.Tensor
    """``(B,)`` frame index per patch."""
    v: torch.Tensor
    """``(B, P, P)`` pixel rows."""
    u: torch.Tensor
    """``(B, P, P)`` pixel columns."""
    rgb: torch.Tensor
    """``(B, P, P, 3)``"""
    valid: torch.Tensor
    """``(B, P, P)`` bool"""


def sample_patches(cam: CameraData, n: int, size: int, gen: torch.Generator) -> PatchBatch:
    nf, h, w = cam.images.shape[:3]
    dev = cam.images.device
    # Drawn where ``gen`` lives: a generator on the device draws there, with no copy.
    g = gen.device
    frame = torch.randint(nf, (n,), generator=gen, device=g).to(dev)
    v0 = torch.randint(h - size + 1, (n,), generator=gen, device=g).to(dev)
    u0 = torch.randint(w - size + 1, (n,), generator=gen, device=g).to(dev)
    off = torch.arange(size, device=dev)
    v = v0[:, None, None] + off[None, :, None]
    u = u0[:, None, None] + off[None, None, :]
    v, u = torch.broadcast_tensors(v, u)
    f = frame[:, None, None].expand_as(v)
    return PatchBatch(frame, v, u, cam.images[f, v, u], cam.valid[f, v, u])


@dataclass
class LidarBatch:
    frame: torch.Tensor
    """``(R,)``"""
    points: torch.Tensor
    """``(R, 3)`` in the LiDAR frame."""


def sample_lidar(lidar: LidarData, n: int, gen: torch.Generator) -> LidarBatch:
    n_points = lidar.points.shape[0]
    idx = torch.randint(n_points, (n,), generator=gen, device=gen.device).to(lidar.points.device)
    return LidarBatch(lidar.frame[idx], lidar.points[idx])


def camera_rays(
    poses: torch.Tensor, cam: CameraData, batch: PatchBatch
) -> tuple[torch.Tensor, torch.Tensor]:
    """World origins and unit directions ``(B*P*P, 3)`` of a patch batch.

    ``poses`` is ``(N_frames, 4, 4)`` ``T_world_cam``; gradients flow into it.
    """
    T = poses[batch.frame]  # (B, 4, 4)
    d_cam = cam.directions[batch.v, batch.u]  # (B, P, P, 3)
    d = torch.einsum("bij,bpqj->bpqi", T[:, :3, :3], d_cam)
    o = T[:, None, None, :3, 3].expand_as(d)
    return o.reshape(-1, 3), d.reshape(-1, 3)


def lidar_rays(
    poses: torch.Tensor, batch: LidarBatch
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """World origins, unit directions, ranges and world endpoints ``(R, ...)``."""
    T = poses[batch.frame]
    rng = batch.points.norm(dim=-1)
    d_l = batch.points / rng[:, None]
    d = (T[:, :3, :3] @ d_l[..., None]).squeeze(-1)
    o = T[:, :3, 3]
    return o, d, rng, o + d * rng[:, None]
