"""PandaSet → drive log: one sequence folder of the devkit's layout.

Uses ``camera/<name>/{NN.jpg, intrinsics.json, poses.json, timestamps.json}`` and
``lidar/{NN.pkl.gz, poses.json, timestamps.json}``. Poses are sensor → world with
``position`` and a w-first ``heading`` quaternion; camera frames are OpenCV's (the devkit
projects with ``K · inv(camera_pose) · p_world``).

The scans are pandas DataFrames in pickles (``x, y, z, i, t, d`` in world coordinates).
Unpickling runs code from the file, so they are read only when the caller passes
``trust_pickles=True`` (``soac convert pandaset --trust-pickles`` on the command line; the
service never converts PandaSet). Each scan is mapped back into the LiDAR's frame with its
own pose; ``--lidar-device`` picks the 360° Pandar64 (``d == 0``, the default) or the
forward PandarGT (``d == 1``).

Conventions resolved: PandaSet has no fixed extrinsics, only per-frame poses, so
``T_ref_s`` is taken from the frame in the middle of the sequence
(``inv(T_world_ref) · T_world_s``); the reference trajectory is the reference camera's
poses at its timestamps. Frames of a sensor without a pose or a timestamp are dropped.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from soac.convert.common import (
    CameraSpec,
    ConvertError,
    Dropped,
    LidarSpec,
    ensure_empty,
    make_manifest,
    quat_wxyz_to_R,
    sensor_id,
    trajectory,
    transform,
)
from soac.log.writer import LogWriter


def _json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise ConvertError(f"{path}: missing") from exc
    except json.JSONDecodeError as exc:
        raise ConvertError(f"{path}: not JSON ({exc})") from exc


def _poses(path: Path) -> list[np.ndarray]:
    out = []
    for i, p in enumerate(_json(path)):
        try:
            h, t = p["heading"], p["position"]
            out.append(transform(quat_wxyz_to_R([h["w"], h["x"], h["y"], h["z"]]),
                                 [t["x"], t["y"], t["z"]]))  # fmt: skip
        except (KeyError, TypeError) as exc:
            raise ConvertError(
                f"{path}[{i}]: needs position x, y, z and heading w, x, y, z"
            ) from exc
    return out


def _stamps_us(path: Path) -> list[int]:
    return [round(float(t) * 1e6) for t in _json(path)]


def _read_scan(path: Path, device: int) -> np.ndarray:
    """World-frame ``(N, 4)`` x, y, z, i of one device from a PandaSet pickle."""
    import pandas as pd

    df = pd.read_pickle(path)
    missing = [c for c in ("x", "y", "z", "i") if c not in df.columns]
    if missing:
        raise ConvertError(f"{path}: scan lacks column(s) {', '.join(missing)}")
    if "d" in df.columns:
        df = df[df["d"] == device]
    return df[["x", "y", "z", "i"]].to_numpy(dtype=np.float64)


def convert_pandaset(
    seq_dir: Path,
    out: Path,
    cameras: tuple[str, ...] = ("front_camera", "front_left_camera", "front_right_camera"),
    lidar: bool = True,
    trust_pickles: bool = False,
    lidar_device: int = 0,
) -> tuple[Path, Dropped]:
    seq_dir, out = Path(seq_dir), Path(out)
    ensure_empty(out)
    if lidar and not trust_pickles:
        raise ConvertError(
            "PandaSet scans are pickles, and unpickling runs code from the file: pass "
            "--trust-pickles if this copy of the data set is trusted (or --no-lidar)"
        )
    cam_poses, cam_t, specs = {}, {}, []
    for name in cameras:
        folder = seq_dir / "camera" / name
        cam_poses[name] = _poses(folder / "poses.json")
        cam_t[name] = _stamps_us(folder / "timestamps.json")
        intr = _json(folder / "intrinsics.json")
        try:
            K = np.array([[intr["fx"], 0, intr["cx"]], [0, intr["fy"], intr["cy"]], [0, 0, 1]],
                         dtype=np.float64)  # fmt: skip
        except KeyError as exc:
            raise ConvertError(f"{folder / 'intrinsics.json'}: needs fx, fy, cx, cy") from exc
        first = sorted(folder.glob("*.jpg"))
        if not first:
            raise ConvertError(f"{folder}: no images")
        with Image.open(first[0]) as im:
            w, h = im.size
        specs.append(CameraSpec(sensor_id(name), w, h, K, np.eye(4)))
    ref = cameras[0]
    mid = len(cam_poses[ref]) // 2
    T_ref_world = np.linalg.inv(cam_poses[ref][mid])
    for spec, name in zip(specs, cameras, strict=True):
        if len(cam_poses[name]) <= mid:
            raise ConvertError(f"camera/{name}/poses.json: fewer poses than {ref}")
        spec.T_ref_s = T_ref_world @ cam_poses[name][mid]
    lidars = []
    if lidar:
        lidar_poses = _poses(seq_dir / "lidar" / "poses.json")
        lidar_t = _stamps_us(seq_dir / "lidar" / "timestamps.json")
        lidars.append(LidarSpec("lidar", T_ref_world @ lidar_poses[min(mid, len(lidar_poses) - 1)]))
    manifest = make_manifest(f"pandaset-{seq_dir.name}", None, sensor_id(ref), specs, lidars)
    writer = LogWriter(out, manifest)
    writer.set_trajectory(trajectory(cam_t[ref], cam_poses[ref]))
    dropped = Dropped()
    for spec, name in zip(specs, cameras, strict=True):
        folder = seq_dir / "camera" / name
        for k, path in enumerate(sorted(folder.glob("*.jpg"))):
            if k >= len(cam_t[name]) or k >= len(cam_poses[name]):
                dropped.add(spec.id, "no pose or timestamp")
                continue
            with Image.open(path) as im:
                writer.add_camera_frame(spec.id, cam_t[name][k], np.asarray(im.convert("RGB")))
    if lidar:
        for k, path in enumerate(sorted((seq_dir / "lidar").glob("*.pkl.gz"))):
            if k >= len(lidar_t) or k >= len(lidar_poses):
                dropped.add("lidar", "no pose or timestamp")
                continue
            world = _read_scan(path, lidar_device)
            T_l_w = np.linalg.inv(lidar_poses[k])
            local = world[:, :3] @ T_l_w[:3, :3].T + T_l_w[:3, 3]
            writer.add_lidar_frame("lidar", lidar_t[k], np.column_stack([local, world[:, 3]]))
    return writer.close(), dropped
