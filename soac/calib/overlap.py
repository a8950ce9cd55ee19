"""Overlap of each camera with the reference at the priors, and the NeRF delays it implies.

Cameras that see little of what the reference sees get their NeRF into registration late
(Sec. 3.6, supplementary Tab. 6), so calibration spreads from the reference outwards.
"""

from __future__ import annotations

import math

import torch

from soac.calib.dataset import CameraData
from soac.calib.params import CalibrationModel
from soac.geometry.se3 import invert, transform_points

_DEPTHS_M = (6.0, 12.0, 25.0)


@torch.no_grad()
def camera_overlap(
    calib: CalibrationModel, cam: CameraData, ref: CameraData, stride: int = 16, frame_step: int = 4
) -> float:
    """Share of ``cam``'s view (points at a few depths) that the reference sees at some frame."""
    if cam.id == ref.id:
        return 1.0
    frames = torch.arange(0, cam.t_rel.shape[0], frame_step, device=cam.t_rel.device)
    d = cam.directions[::stride, ::stride].reshape(-1, 3)
    pts_cam = torch.cat([d / d[:, 2:3].clamp_min(1e-3) * z for z in _DEPTHS_M])
    pts_cam = pts_cam[d.repeat(len(_DEPTHS_M), 1)[:, 2] > 0.05]
    T_cam = calib.poses(cam.id, cam.t_rel[frames])
    T_ref = calib.poses(ref.id, ref.t_rel)
    T_ref_inv = invert(T_ref)
    seen = torch.zeros(frames.shape[0], pts_cam.shape[0], dtype=torch.bool, device=d.device)
    for i in range(frames.shape[0]):
        world = transform_points(T_cam[i], pts_cam)
        p = transform_points(T_ref_inv[:, None], world[None])  # (N_ref, P, 3)
        _, vis = ref.pinhole.project(p)
        seen[i] = vis.any(0)
    return float(seen.float().mean())


def default_delay(overlap: float, epochs: int) -> int:
    """No delay at half overlap or more; up to 45% of the epochs with none."""
    return math.ceil(epochs * 0.45 * (1.0 - min(overlap / 0.5, 1.0)) - 1e-9)
