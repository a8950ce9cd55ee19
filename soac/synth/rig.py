"""The synthetic vehicle's sensor rig: mounts in the body frame, intrinsics, clocks.

Body frame: x forward, y left, z up, on the ground. Cameras use OpenCV axes; the LiDAR uses
x forward, y left, z up. The reference camera looks straight ahead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from soac.geometry.se3 import euler_xyz_to_rotmat, make_transform

# Columns: the camera's x (right), y (down), z (forward) axes in body coordinates.
_R_BODY_CAM0 = torch.tensor(
    [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]], dtype=torch.float64
)


@dataclass(frozen=True)
class Mount:
    id: str
    kind: str
    position: tuple[float, float, float]
    yaw_deg: float
    pitch_deg: float = 0.0


CAMERA_MOUNTS_5 = (
    Mount("cam_front", "camera", (1.6, 0.0, 1.55), 0.0, -2.0),
    Mount("cam_front_left", "camera", (1.5, 0.45, 1.55), 55.0, -2.0),
    Mount("cam_front_right", "camera", (1.5, -0.45, 1.55), -55.0, -2.0),
    Mount("cam_side_left", "camera", (0.9, 0.9, 1.5), 110.0, -3.0),
    Mount("cam_side_right", "camera", (0.9, -0.9, 1.5), -110.0, -3.0),
)
LIDAR_MOUNT = Mount("lidar_top", "lidar", (1.0, 0.0, 1.95), 0.0)
HFOV_DEG = 80.0
LIDAR_BEAMS = 32
LIDAR_ELEVATION_DEG = (-25.0, 12.0)
LIDAR_AZIMUTH_STEPS = 1024
LIDAR_MAX_RANGE = 90.0


def mount_transform(m: Mount, jitter_deg: np.ndarray) -> torch.Tensor:
    """``T_body_s`` of a mount, with a small per-log deviation (roll, pitch, yaw in degrees)."""
    angles = torch.tensor(
        [jitter_deg[0], m.pitch_deg + jitter_deg[1], m.yaw_deg + jitter_deg[2]], dtype=torch.float64
    )
    if m.kind == "camera":
        # Yaw about body z, pitch about the body's lateral axis, roll about the optical axis.
        yaw = euler_xyz_to_rotmat(torch.tensor([0.0, 0.0, angles[2]], dtype=torch.float64))
        pitch = euler_xyz_to_rotmat(torch.tensor([0.0, -angles[1], 0.0], dtype=torch.float64))
        roll = euler_xyz_to_rotmat(torch.tensor([0.0, 0.0, angles[0]], dtype=torch.float64))
        R = yaw @ pitch @ _R_BODY_CAM0 @ roll
    else:
        R = euler_xyz_to_rotmat(angles)
    return make_transform(R, torch.tensor(m.position, dtype=torch.float64))


def focal_for(width: int) -> float:
    return (width / 2.0) / math.tan(math.radians(HFOV_DEG) / 2.0)


def lidar_directions() -> torch.Tensor:
    """``(B * A, 3)`` unit beam directions in the LiDAR frame, beam-major."""
    elev = torch.deg2rad(torch.linspace(*LIDAR_ELEVATION_DEG, LIDAR_BEAMS, dtype=torch.float64))
    azim = torch.linspace(0, 2 * math.pi, LIDAR_AZIMUTH_STEPS + 1, dtype=torch.float64)[:-1]
    e, a = torch.meshgrid(elev, azim, indexing="ij")
    d = torch.stack([torch.cos(e) * torch.cos(a), torch.cos(e) * torch.sin(a), torch.sin(e)], -1)
    return d.reshape(-1, 3)
