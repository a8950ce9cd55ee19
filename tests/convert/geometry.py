"""Rig geometry for the converter fixtures, written in each source's own conventions."""

from __future__ import annotations

import numpy as np
import roma
import torch

# Camera axes (x right, y down, z forward) in a vehicle frame with x forward, y left, z up.
R_VEH_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
W, H = 64, 40
K = np.array([[50.0, 0.0, 31.5], [0.0, 52.0, 19.5], [0.0, 0.0, 1.0]])


def rot(rotvec_deg: list[float]) -> np.ndarray:
    v = torch.tensor(np.radians(rotvec_deg), dtype=torch.float64)
    return roma.rotvec_to_rotmat(v).numpy()


def T(R: np.ndarray, t: list[float]) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = R
    out[:3, 3] = t
    return out


def vehicle_pose(k: int) -> np.ndarray:
    """World from vehicle at frame ``k``: driving along x, turning slowly, a little pitch."""
    return T(rot([0.3 * k, 0.5, 2.0 * k]), [100.0 + 1.5 * k, 20.0 + 0.1 * k * k, 3.0])


def pixel_ray_point(K_: np.ndarray, uv: tuple[float, float], depth: float) -> np.ndarray:
    """The camera-frame point at ``depth`` on the ray of pixel ``uv`` (homogeneous)."""
    p = depth * np.linalg.inv(K_) @ np.array([uv[0], uv[1], 1.0])
    return np.append(p, 1.0)


def quat_wxyz(R: np.ndarray) -> list[float]:
    q = roma.rotmat_to_unitquat(torch.tensor(R, dtype=torch.float64)).numpy()  # x, y, z, w
    return [float(q[3]), float(q[0]), float(q[1]), float(q[2])]


def random_image(rng: np.random.Generator) -> np.ndarray:
    return rng.integers(0, 255, size=(H, W, 3), dtype=np.uint8)


def random_points(rng: np.random.Generator, n: int = 300) -> np.ndarray:
    pts = rng.uniform([-20, -20, -2], [20, 20, 3], size=(n, 3))
    return np.concatenate([pts, np.full((n, 1), 0.1)], axis=1).astype(np.float32)


def vehicle_pose_at(t_s: float) -> np.ndarray:
    """World from vehicle at time ``t_s``: constant yaw rate and velocity, so that the
    linear / SLERP interpolation between trajectory samples is exact for the vehicle."""
    return T(rot([0.0, 0.0, 8.0 * t_s]), [50.0 + 6.0 * t_s, -3.0 + 1.0 * t_s, 1.0])
