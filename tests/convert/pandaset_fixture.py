"""A tiny PandaSet sequence in the devkit's layout (pickled DataFrames, world-frame scans)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from tests.convert.geometry import (
    R_VEH_CAM,
    K,
    T,
    pixel_ray_point,
    quat_wxyz,
    random_image,
    random_points,
    rot,
    vehicle_pose_at,
)

MARKER = 0.777
T0_S = 1_557_540_000.0


@dataclass
class PandaSetFixture:
    root: Path
    marker_frame: int
    marker_uv: tuple[float, float]


def _pose_json(Tm: np.ndarray) -> dict[str, dict[str, float]]:
    q = quat_wxyz(Tm[:3, :3])
    return {"position": dict(zip("xyz", map(float, Tm[:3, 3]), strict=True)),
            "heading": dict(zip("wxyz", q, strict=True))}  # fmt: skip


def write_pandaset(root: Path, frames: int = 16, seed: int = 0) -> PandaSetFixture:
    import pandas as pd

    rng = np.random.default_rng(seed)
    rig = {
        "front_camera": T(rot([0.3, 0.2, -0.4]) @ R_VEH_CAM, [1.6, 0.0, 1.5]),
        "front_left_camera": T(rot([0.0, 0.0, 60.0]) @ rot([0.1, -0.2, 0.3]) @ R_VEH_CAM,
                               [1.4, 0.4, 1.5]),
    }  # fmt: skip
    T_veh_lidar = T(rot([0.2, 0.1, 90.0]), [1.0, 0.0, 1.9])
    times = [T0_S + 0.1 * k for k in range(frames)]
    for name, T_vc in rig.items():
        d = root / "camera" / name
        d.mkdir(parents=True)
        (d / "intrinsics.json").write_text(json.dumps(
            {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}))  # fmt: skip
        (d / "timestamps.json").write_text(json.dumps(times))
        (d / "poses.json").write_text(json.dumps(
            [_pose_json(vehicle_pose_at(t - T0_S) @ T_vc) for t in times]))  # fmt: skip
        for k in range(frames):
            Image.fromarray(random_image(rng)).save(d / f"{k:02d}.jpg", quality=92)
    lid = root / "lidar"
    lid.mkdir(parents=True)
    (lid / "timestamps.json").write_text(json.dumps(times))
    (lid / "poses.json").write_text(json.dumps(
        [_pose_json(vehicle_pose_at(t - T0_S) @ T_veh_lidar) for t in times]))  # fmt: skip
    marker_frame, marker_uv = 7, (44.0, 10.5)
    for k, t in enumerate(times):
        T_w_l = vehicle_pose_at(t - T0_S) @ T_veh_lidar
        local = random_points(rng)
        world = local[:, :3] @ T_w_l[:3, :3].T + T_w_l[:3, 3]
        rows = [np.column_stack([world, local[:, 3], np.full(len(world), t), np.zeros(len(world))])]
        # The forward PandarGT's points (d == 1) must not end up in the Pandar64's frames.
        rows.append(np.array([[world[0, 0], world[0, 1], world[0, 2], 0.5, t, 1.0]]))
        if k == marker_frame:
            T_w_c = vehicle_pose_at(t - T0_S) @ rig["front_left_camera"]
            p = T_w_c @ pixel_ray_point(K, marker_uv, 8.0)
            rows.append(np.array([[p[0], p[1], p[2], MARKER, t, 0.0]]))
        df = pd.DataFrame(np.vstack(rows), columns=["x", "y", "z", "i", "t", "d"])
        df.to_pickle(lid / f"{k:02d}.pkl.gz")
    return PandaSetFixture(root, marker_frame, marker_uv)
