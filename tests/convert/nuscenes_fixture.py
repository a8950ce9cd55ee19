"""A tiny nuScenes scene in its own layout: JSON tables, JPEG images, .pcd.bin sweeps."""

from __future__ import annotations

import json
from dataclasses import dataclass
from itertools import pairwise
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
    quat_wxyz,
    random_image,
    random_points,
    rot,
    vehicle_pose_at,
)

MARKER = 0.777
T0_US = 1_532_402_927_647_951


@dataclass
class NuScenesFixture:
    root: Path
    marker_t_us: int
    marker_uv: tuple[float, float]
    """Pixel of CAM_FRONT_LEFT at ``marker_t_us`` where the marker point of that sweep lies."""


def static_world(rng: np.random.Generator) -> np.ndarray:
    """A street of box-shaped buildings and a ground plane, in world coordinates."""
    ground = np.column_stack([rng.uniform(20, 90, 3000), rng.uniform(-25, 25, 3000),
                              np.zeros(3000)])  # fmt: skip
    parts = [ground]
    for x0 in range(25, 90, 9):
        for side in (-1, 1):
            w, d, h = rng.uniform(4, 8), rng.uniform(3, 6), rng.uniform(4, 12)
            y0 = side * rng.uniform(8, 14)
            n = 500
            face = rng.integers(0, 3, n)
            u, v = rng.uniform(0, 1, n), rng.uniform(0, 1, n)
            x = np.where(face == 0, x0 + u * w, np.where(face == 1, x0, x0 + w))
            y = np.where(face == 0, y0 - side * d * 0, y0 + side * u * d)
            parts.append(np.column_stack([x, y, v * h]))
    return np.vstack(parts)


def write_nuscenes(
    root: Path, version: str = "v1.0-mini", seed: int = 0, static: bool = False
) -> NuScenesFixture:
    rng = np.random.default_rng(seed)
    world = static_world(rng) if static else None
    meta = root / version
    meta.mkdir(parents=True)
    rig = {
        "CAM_FRONT": ("camera", T(rot([0.5, -0.3, 0.4]) @ R_VEH_CAM, [1.7, 0.02, 1.5])),
        "CAM_FRONT_LEFT": ("camera", T(rot([0.0, 0.0, 55.0]) @ rot([0.2, 0.1, -0.3]) @ R_VEH_CAM,
                                       [1.5, 0.5, 1.52])),
        "LIDAR_TOP": ("lidar", T(rot([0.0, 0.0, -90.0]) @ rot([0.3, 0.4, 0.2]), [0.94, 0.0, 1.84])),
    }  # fmt: skip
    sensors, calibs = [], []
    for ch, (modality, T_ego_s) in rig.items():
        sensors.append({"token": f"s-{ch}", "channel": ch, "modality": modality})
        calibs.append({
            "token": f"c-{ch}", "sensor_token": f"s-{ch}",
            "translation": T_ego_s[:3, 3].tolist(), "rotation": quat_wxyz(T_ego_s[:3, :3]),
            "camera_intrinsic": K.tolist() if modality == "camera" else [],
        })  # fmt: skip
    # Key frames every 0.5 s; cameras at 12 Hz and the LiDAR at 20 Hz in between.
    n_samples = 4
    samples = [
        {"token": f"smp{i}", "scene_token": "scn0", "timestamp": T0_US + 500_000 * i,
         "prev": f"smp{i - 1}" if i else "", "next": f"smp{i + 1}" if i < n_samples - 1 else ""}
        for i in range(n_samples)
    ]  # fmt: skip
    span_us = 500_000 * (n_samples - 1)
    sample_data, ego_poses = [], []
    marker_t = T0_US + 750_000
    marker_uv = (40.5, 22.25)
    for ch, (modality, T_ego_s) in rig.items():
        period = 50_000 if modality == "lidar" else 83_333
        times = list(range(T0_US, T0_US + span_us + 1, period))
        if marker_t not in times and ch != "CAM_FRONT":
            times = sorted({*times, marker_t})
        # As the data set lays them out: key frames under samples/, the rest under sweeps/.
        for top in ("samples", "sweeps"):
            (root / top / ch).mkdir(parents=True)
        first = len(sample_data)
        for j, t_us in enumerate(times):
            token = f"sd-{ch}-{j}"
            key = min(range(n_samples), key=lambda i: abs(samples[i]["timestamp"] - t_us))
            T_g_ego = vehicle_pose_at((t_us - T0_US) * 1e-6)
            ego_poses.append({"token": f"ep-{token}", "timestamp": t_us,
                              "translation": T_g_ego[:3, 3].tolist(),
                              "rotation": quat_wxyz(T_g_ego[:3, :3])})  # fmt: skip
            top = "samples" if t_us == samples[key]["timestamp"] else "sweeps"
            stem = f"{top}/{ch}/n015-2018-07-24-11-22-45+0800__{ch}__{t_us}"
            if modality == "camera":
                name = f"{stem}.jpg"
                Image.fromarray(random_image(rng)).save(root / name, quality=90)
            else:
                name = f"{stem}.pcd.bin"
                if world is None:
                    pts = random_points(rng)
                else:
                    T_l_w = np.linalg.inv(T_g_ego @ T_ego_s)
                    local = (T_l_w[:3, :3] @ world.T).T + T_l_w[:3, 3]
                    local = local[np.linalg.norm(local, axis=1) < 60.0]
                    pts = np.column_stack([local, np.full(len(local), 0.1)]).astype(np.float32)
                if t_us == marker_t:
                    T_ego_cam = rig["CAM_FRONT_LEFT"][1]
                    p_world = T_g_ego @ T_ego_cam @ pixel_ray_point(K, marker_uv, 9.0)
                    p_l = np.linalg.inv(T_g_ego @ T_ego_s) @ p_world
                    pts = np.vstack([pts, np.append(p_l[:3], MARKER).astype(np.float32)])
                ring = np.zeros((len(pts), 1), np.float32)
                np.hstack([pts, ring]).astype("<f4").tofile(root / name)
            sample_data.append({
                "token": token, "sample_token": samples[key]["token"],
                "ego_pose_token": f"ep-{token}", "calibrated_sensor_token": f"c-{ch}",
                "timestamp": t_us, "fileformat": "jpg" if modality == "camera" else "pcd",
                "is_key_frame": t_us == samples[key]["timestamp"],
                "height": H if modality == "camera" else 0,
                "width": W if modality == "camera" else 0,
                "filename": name, "prev": "", "next": "",
            })  # fmt: skip
        # Each channel's records are chained in time, as in the data set.
        chain = sample_data[first:]
        for a, b in pairwise(chain):
            a["next"], b["prev"] = b["token"], a["token"]
    tables = {
        "scene": [{"token": "scn0", "name": "scene-0061", "log_token": "log0",
                   "nbr_samples": n_samples, "first_sample_token": "smp0",
                   "last_sample_token": f"smp{n_samples - 1}", "description": "fixture"}],
        "sample": samples,
        "sample_data": sample_data,
        "calibrated_sensor": calibs,
        "sensor": sensors,
        "ego_pose": ego_poses,
        "log": [{"token": "log0", "logfile": "n015-2018-07-24-11-22-45+0800", "vehicle": "n015",
                 "date_captured": "2018-07-24", "location": "singapore-onenorth"}],
    }  # fmt: skip
    for name, rows in tables.items():
        (meta / f"{name}.json").write_text(json.dumps(rows))
    return NuScenesFixture(root, marker_t, marker_uv)
