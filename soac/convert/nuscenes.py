"""nuScenes → drive log, read from its JSON tables directly (no devkit needed).

Uses ``<version>/{scene,sample,sample_data,calibrated_sensor,sensor,ego_pose,log}.json``,
the images (JPEG, key frames and sweeps) and ``.pcd.bin`` scans (float32 x, y, z,
intensity, ring; the ring is dropped). ``calibrated_sensor`` gives sensor → ego with
w-first quaternions; ``ego_pose`` gives ego → global at each sample_data's own timestamp
(microseconds).

Conventions resolved: ``T_ref_s = T_ego_ref⁻¹ · T_ego_s`` (every sensor is rigid on the ego
frame); the reference trajectory is ``T_global_ego(t) · T_ego_ref`` at the reference camera's
own sample_data times (``--trajectory ego``). nuScenes ego poses are planar (no pitch or
roll), which is why the paper ran LiDAR odometry instead: ``--trajectory lidar-odometry``
registers the LiDAR sweeps with KISS-ICP (``pip install kiss-icp``) and maps the odometry
into the reference camera with the dataset's extrinsic. Camera sweeps between key frames are
kept; radar channels are not read.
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

TABLES = ("scene", "sample", "sample_data", "calibrated_sensor", "sensor", "ego_pose", "log")


def _load(meta: Path, name: str) -> list[dict[str, Any]]:
    path = meta / f"{name}.json"
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise ConvertError(f"{path}: missing") from exc
    except json.JSONDecodeError as exc:
        raise ConvertError(f"{path}: not JSON ({exc})") from exc
    if not isinstance(data, list):
        raise ConvertError(f"{path}: expected a list of records")
    return data


def _T(rec: dict[str, Any], where: str) -> np.ndarray:
    try:
        return transform(quat_wxyz_to_R(rec["rotation"]), rec["translation"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ConvertError(f"{where}: bad translation/rotation ({exc})") from exc


def _read_pcd_bin(path: Path) -> np.ndarray:
    raw = np.fromfile(path, dtype="<f4")
    if raw.size % 5:
        raise ConvertError(f"{path}: size is not a multiple of 5 float32 (x, y, z, i, ring)")
    return raw.reshape(-1, 5)[:, :4]


def lidar_odometry(scans: list[np.ndarray]) -> list[np.ndarray]:
    """``T_first_lidar`` per scan from KISS-ICP (an optional dependency)."""
    try:
        from kiss_icp.config import load_config
        from kiss_icp.kiss_icp import KissICP
    except ImportError as exc:
        raise ConvertError(
            "--trajectory lidar-odometry needs KISS-ICP: pip install kiss-icp"
        ) from exc
    config = load_config(None)
    # The sweeps carry no per-point times, so there is nothing to deskew with.
    config.data.deskew = False
    config.mapping.voxel_size = 0.5
    odom = KissICP(config=config)
    poses = []
    for pts in scans:
        xyz = np.ascontiguousarray(pts[:, :3], dtype=np.float64)
        odom.register_frame(xyz, np.zeros(len(xyz)))
        poses.append(np.asarray(odom.last_pose, dtype=np.float64))
    return poses


def convert_nuscenes(
    dataroot: Path,
    scene: str,
    out: Path,
    version: str = "v1.0-mini",
    cameras: tuple[str, ...] = ("CAM_FRONT", "CAM_FRONT_LEFT", "CAM_FRONT_RIGHT"),
    lidar: str | None = "LIDAR_TOP",
    trajectory_source: str = "ego",
) -> tuple[Path, Dropped]:
    dataroot, out = Path(dataroot), Path(out)
    ensure_empty(out)
    meta = dataroot / version
    t = {name: _load(meta, name) for name in TABLES}
    scenes = [s for s in t["scene"] if s.get("name") == scene]
    if not scenes:
        names = ", ".join(sorted(s.get("name", "?") for s in t["scene"])[:10])
        raise ConvertError(f"--scene {scene}: not in {meta}/scene.json (have {names})")
    sc = scenes[0]
    samples = {s["token"] for s in t["sample"] if s.get("scene_token") == sc["token"]}
    sensor_by_token = {s["token"]: s for s in t["sensor"]}
    calib_by_token = {c["token"]: c for c in t["calibrated_sensor"]}
    ego_by_token = {e["token"]: e for e in t["ego_pose"]}
    log_rec = next((lg for lg in t["log"] if lg["token"] == sc.get("log_token")), {})

    by_channel: dict[str, list[dict[str, Any]]] = {}
    calib_of: dict[str, dict[str, Any]] = {}
    for sd in t["sample_data"]:
        if sd.get("sample_token") not in samples:
            continue
        cs = calib_by_token.get(sd["calibrated_sensor_token"])
        if cs is None:
            raise ConvertError(f"sample_data {sd['token']}: unknown calibrated_sensor")
        channel = sensor_by_token[cs["sensor_token"]]["channel"]
        by_channel.setdefault(channel, []).append(sd)
        calib_of[channel] = cs
    wanted = list(cameras) + ([lidar] if lidar else [])
    for ch in wanted:
        if ch not in by_channel:
            raise ConvertError(f"channel {ch}: no sample_data in scene {scene} "
                               f"(have {', '.join(sorted(by_channel))})")  # fmt: skip
    for rows in by_channel.values():
        rows.sort(key=lambda r: r["timestamp"])

    ref = cameras[0]
    T_ego = {ch: _T(calib_of[ch], f"calibrated_sensor of {ch}") for ch in wanted}
    T_ref_ego = np.linalg.inv(T_ego[ref])
    specs = []
    for ch in cameras:
        first = by_channel[ch][0]
        K = np.asarray(calib_of[ch].get("camera_intrinsic"), dtype=np.float64)
        if K.shape != (3, 3):
            raise ConvertError(f"calibrated_sensor of {ch}: camera_intrinsic is not 3 x 3")
        specs.append(CameraSpec(sensor_id(ch), int(first["width"]), int(first["height"]), K,
                                T_ref_ego @ T_ego[ch]))  # fmt: skip
    lidars = [LidarSpec(sensor_id(lidar), T_ref_ego @ T_ego[lidar])] if lidar else []
    vehicle = sensor_id(log_rec["vehicle"]) if log_rec.get("vehicle") else None
    manifest = make_manifest(f"nuscenes-{scene}", vehicle, sensor_id(ref), specs, lidars)

    dropped = Dropped()
    if trajectory_source == "ego":
        traj_t = [sd["timestamp"] for sd in by_channel[ref]]
        traj_T = [_T(ego_by_token[sd["ego_pose_token"]], f"ego_pose of {sd['token']}")
                  @ T_ego[ref] for sd in by_channel[ref]]  # fmt: skip
    elif trajectory_source == "lidar-odometry":
        if not lidar:
            raise ConvertError("--trajectory lidar-odometry needs a LiDAR channel")
        rows = by_channel[lidar]
        scans = [_read_pcd_bin(dataroot / r["filename"]) for r in rows]
        odo = lidar_odometry(scans)
        # Anchor the odometry at the first sweep's ego pose so that the world is nuScenes'.
        T_w_l0 = _T(ego_by_token[rows[0]["ego_pose_token"]], "ego_pose") @ T_ego[lidar]
        T_l_ref = np.linalg.inv(T_ego[lidar]) @ T_ego[ref]
        traj_t = [r["timestamp"] for r in rows]
        traj_T = [T_w_l0 @ P @ T_l_ref for P in odo]
    else:
        raise ConvertError(f"--trajectory {trajectory_source}: use ego or lidar-odometry")

    writer = LogWriter(out, manifest)
    writer.set_trajectory(trajectory(traj_t, traj_T))
    for ch, spec in zip(cameras, specs, strict=True):
        last = None
        for sd in by_channel[ch]:
            if sd["timestamp"] == last:
                dropped.add(spec.id, "same timestamp twice")
                continue
            path = dataroot / sd["filename"]
            if not path.is_file():
                dropped.add(spec.id, "image file missing")
                continue
            with Image.open(path) as im:
                image = np.asarray(im.convert("RGB"))
            writer.add_camera_frame(spec.id, int(sd["timestamp"]), image)
            last = sd["timestamp"]
    if lidar:
        lid = lidars[0].id
        last = None
        for sd in by_channel[lidar]:
            path = dataroot / sd["filename"]
            if sd["timestamp"] == last:
                dropped.add(lid, "same timestamp twice")
                continue
            if not path.is_file():
                dropped.add(lid, "scan file missing")
                continue
            writer.add_lidar_frame(lid, int(sd["timestamp"]), _read_pcd_bin(path))
            last = sd["timestamp"]
    return writer.close(), dropped
