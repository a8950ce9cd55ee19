"""Motion compensation of spinning-LiDAR sweeps to their frame's stamp.

A drive log's scans are motion-compensated to the frame's timestamp (the format's rule). A
raw sweep is not: a 10 Hz spinning LiDAR on a car at 10 m/s moves a metre between the first
and the last point of one turn. Each point is moved from the LiDAR's pose at its firing time
to its pose at the stamp, both along the reference trajectory through the LiDAR's extrinsic.
"""

from __future__ import annotations

import numpy as np
import torch

from soac.geometry.se3 import invert, make_transform
from soac.geometry.trajectory import Trajectory


def azimuth_times(
    points: np.ndarray,
    spin_hz: float,
    *,
    clockwise: bool = True,
    stamp_azimuth_rad: float = 0.0,
) -> np.ndarray:
    """Firing time of each point relative to the stamp, from its azimuth, in seconds.

    Args:
        points: ``(N, >=2)`` points in the LiDAR frame (x forward, y left, as Velodynes).
        spin_hz: turns per second.
        clockwise: the head turns clockwise seen from above (azimuth ``atan2(y, x)``
            falling over time), as Velodyne's HDL-64E does.
        stamp_azimuth_rad: where the head points at the stamp (KITTI triggers its cameras,
            and stamps the sweep, as it faces forward: 0).

    Returns:
        ``(N,)`` seconds in ``[-0.5, 0.5)`` turns: the seam lies opposite the stamp azimuth.
    """
    if points.ndim != 2 or points.shape[1] < 2:
        raise ValueError(f"azimuth_times: points must be (N, >=2), got {points.shape}")
    if not spin_hz > 0:
        raise ValueError(f"azimuth_times: spin_hz must be > 0, got {spin_hz}")
    az = np.arctan2(points[:, 1].astype(np.float64), points[:, 0].astype(np.float64))
    ahead = (stamp_azimuth_rad - az) if clockwise else (az - stamp_azimuth_rad)
    turns = (ahead / (2 * np.pi) + 0.5) % 1.0 - 0.5
    return turns / spin_hz


def deskew_sweep(
    points: np.ndarray,
    dt_s: np.ndarray,
    trajectory: Trajectory,
    stamp_s: float,
    T_ref_lidar: np.ndarray,
) -> np.ndarray:
    """Points fired at ``stamp_s + dt_s`` expressed in the LiDAR frame at ``stamp_s``.

    Args:
        points: ``(N, 3)`` or ``(N, 4)`` (extra columns, e.g. intensity, are kept).
        dt_s: ``(N,)`` firing times relative to the stamp, seconds.
        trajectory: ``T_world_ref(t)``; times up to half a sweep past its ends continue the
            edge segments' motion.
        stamp_s: the frame's stamp in the trajectory's relative seconds (reference clock).
        T_ref_lidar: ``(4, 4)`` the LiDAR's extrinsic (the rig's current calibration; its
            error enters only through the rotation of the short motion, second order).

    Returns:
        A float32 array of the shape of ``points``.
    """
    if points.ndim != 2 or points.shape[1] < 3 or dt_s.shape != (points.shape[0],):
        raise ValueError(f"deskew_sweep: points {points.shape} and dt_s {dt_s.shape} do not match")
    times = torch.as_tensor(stamp_s + dt_s, dtype=torch.float64)
    R, t = trajectory.rotation_translation(times.to(trajectory.device), extrapolate=True)
    T_w_ref = make_transform(R.double().cpu(), t.double().cpu())  # (N, 4, 4)
    stamp = torch.tensor([stamp_s], dtype=torch.float64, device=trajectory.device)
    T_ref0_w = invert(trajectory(stamp).double().cpu())[0]
    T = torch.as_tensor(T_ref_lidar, dtype=torch.float64)
    # T_lidar(stamp)^-1 · T_lidar(fired) = T⁻¹ · T_ref0_w · T_w_ref(fired) · T
    M = invert(T) @ T_ref0_w @ T_w_ref @ T
    p = torch.as_tensor(points[:, :3], dtype=torch.float64)
    moved = (M[:, :3, :3] @ p[..., None]).squeeze(-1) + M[:, :3, 3]
    out = np.array(points, dtype=np.float32, copy=True)
    out[:, :3] = moved.numpy().astype(np.float32)
    return out
