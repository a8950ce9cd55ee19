"""A tiny KITTI-360 sequence in its own layout, built from a known rig."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np
from PIL import Image

from tests.convert.geometry import (
    R_VEH_CAM,
    H,
    K,
    T,
    W,
    pixel_ray_point,
    random_image,
    random_points,
    rot,
    vehicle_pose,
)

SEQ = "2013_05_28_drive_0009_sync"
MARKER = 0.777


@dataclass
class Kitti360Fixture:
    root: Path
    frames: int
    no_pose: int
    marker_frame: int
    marker_uv: tuple[float, float]
    """Pixel of image_01 where the marker point of ``marker_frame``'s scan lies."""


def _fmt(M: np.ndarray) -> str:
    return " ".join(f"{v:.12e}" for v in M.reshape(-1))


def write_kitti360(root: Path, frames: int = 24, seed: int = 0) -> Kitti360Fixture:
    rng = np.random.default_rng(seed)
    T_pose_cam0 = T(rot([0.4, -0.3, 0.2]) @ R_VEH_CAM, [1.5, 0.3, 0.9])
    T_pose_cam1 = T(rot([-0.2, 0.5, 0.1]) @ R_VEH_CAM, [1.52, -0.29, 0.91])
    R_rect = {"00": rot([0.3, 0.1, -0.2]), "01": rot([-0.1, 0.4, 0.2])}
    T_pose_velo = T(rot([0.5, 0.2, 1.0]), [0.8, 0.0, 1.7])
    calib = root / "calibration"
    calib.mkdir(parents=True)
    # The shipped perspective.txt opens with its date and the checkerboard's corner
    # distance, and keeps the unrectified K, D, R, T and S of each camera beside the
    # rectified ones.
    lines = ["calib_time: 17-Feb-2016 14:23:48", "corner_dist: 0.100000"]
    for idx in ("00", "01"):
        lines += [f"S_{idx}: {W + 8:.6f} {H + 4:.6f}", f"K_{idx}: {_fmt(K)}",
                  f"D_{idx}: -0.344441 0.141678 0.000414 -0.000222 -0.029608",
                  f"R_{idx}: {_fmt(np.eye(3))}",
                  f"T_{idx}: 0.000000 0.000000 0.000000"]  # fmt: skip
    for idx in ("00", "01"):
        P = np.hstack([K, np.array([[-30.0 if idx == "01" else 0.0], [0.0], [0.0]])])
        lines += [f"S_rect_{idx}: {W} {H}", f"R_rect_{idx}: {_fmt(R_rect[idx])}",
                  f"P_rect_{idx}: {_fmt(P)}"]  # fmt: skip
    (calib / "perspective.txt").write_text("\n".join(lines) + "\n")
    (calib / "calib_cam_to_pose.txt").write_text(
        f"image_00: {_fmt(T_pose_cam0[:3])}\nimage_01: {_fmt(T_pose_cam1[:3])}\n"
    )
    (calib / "calib_cam_to_velo.txt").write_text(
        _fmt((np.linalg.inv(T_pose_velo) @ T_pose_cam0)[:3]) + "\n"
    )
    no_pose = 10
    poses = root / "data_poses" / SEQ
    poses.mkdir(parents=True)
    rows = []
    for k in range(frames):
        if k == no_pose:
            continue
        cam0_to_world = vehicle_pose(k) @ T_pose_cam0 @ T(R_rect["00"].T, [0, 0, 0])
        rows.append(f"{k} {_fmt(cam0_to_world)}")
    (poses / "cam0_to_world.txt").write_text("\n".join(rows) + "\n")

    t0 = datetime(2013, 5, 28, 8, 46, 2, 870014)
    stamps = "\n".join(
        (t0 + timedelta(milliseconds=100 * k)).strftime("%Y-%m-%d %H:%M:%S.%f") + "000"
        for k in range(frames)
    ) + "\n"  # fmt: skip
    for cam in ("image_00", "image_01"):
        d = root / "data_2d_raw" / SEQ / cam / "data_rect"
        d.mkdir(parents=True)
        (d.parent / "timestamps.txt").write_text(stamps)
        for k in range(frames):
            Image.fromarray(random_image(rng)).save(d / f"{k:010d}.png")
    velo = root / "data_3d_raw" / SEQ / "velodyne_points" / "data"
    velo.mkdir(parents=True)
    (velo.parent / "timestamps.txt").write_text(stamps)
    marker_frame, marker_uv = 9, (20.25, 13.5)
    for k in range(frames):
        pts = random_points(rng)
        if k == marker_frame:
            # The devkit's way back from a pixel of rectified image_01 to the world.
            p_rect1 = pixel_ray_point(K, marker_uv, 12.0)
            p_cam1 = T(R_rect["01"].T, [0, 0, 0]) @ p_rect1
            p_world = vehicle_pose(k) @ T_pose_cam1 @ p_cam1
            p_velo = np.linalg.inv(vehicle_pose(k) @ T_pose_velo) @ p_world
            pts = np.vstack([pts, np.append(p_velo[:3], MARKER).astype(np.float32)])
        pts.astype("<f4").tofile(velo / f"{k:010d}.bin")
    return Kitti360Fixture(root, frames, no_pose, marker_frame, marker_uv)
