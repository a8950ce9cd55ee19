"""KITTI-360 → drive log: rectified perspective cameras, the Velodyne, cam0's poses.

Uses ``calibration/perspective.txt`` (``P_rect_0X``: K; ``R_rect_0X``; ``S_rect_0X``: size),
``calibration/calib_cam_to_pose.txt`` (unrectified camera → IMU/pose frame),
``calibration/calib_cam_to_velo.txt`` (unrectified camera 00 → Velodyne),
``data_2d_raw/<seq>/image_0X/data_rect/*.png`` with ``timestamps.txt``,
``data_3d_raw/<seq>/velodyne_points/data/*.bin`` (float32 x, y, z, i) with
``timestamps.txt``, and ``data_poses/<seq>/cam0_to_world.txt`` (frame index, 4 x 4
rectified camera 00 → world).

Conventions resolved: the reference is rectified ``image_00``; a rectified camera is its
unrectified one rotated by ``R_rect`` (``x_rect = R_rect · x_cam``), so
``T_ref_s = R_rect_00 · T_pose_cam00⁻¹ · T_pose_cam0X · R_rect_0X⁻¹``; the stereo baseline in
``P_rect_01[0, 3]`` is not used (the chain above carries it). Frames without a pose in
``cam0_to_world.txt`` and frames outside ``--frames`` are dropped and counted. Fisheye
cameras (``image_02``, ``image_03``) are not perspective and are refused.

The Velodyne sweeps are raw: the HDL-64E turns clockwise at 10 Hz and is stamped (and the
cameras triggered) as it faces forward, so the seam lies behind the car. Each point is
deskewed from its firing time, read off its azimuth, to the stamp along the trajectory
through the data set's extrinsic (``soac.convert.deskew``); ``deskew=False`` keeps them raw.
Measured on the real sample: ``benchmarks/results/2026-12-22-kitti360-deskew/``.
"""

from __future__ import annotations

from datetime import datetime
from pathlib import Path

import numpy as np
from PIL import Image

from soac.convert.common import (
    CameraSpec,
    ConvertError,
    Dropped,
    LidarSpec,
    ensure_empty,
    homogeneous,
    make_manifest,
    read_matrix,
    sensor_id,
    trajectory,
)
from soac.convert.deskew import azimuth_times, deskew_sweep
from soac.geometry.trajectory import Trajectory
from soac.log.writer import LogWriter

VELODYNE_SPIN_HZ = 10.0


# Keys the data set documents as text, not numbers: ``perspective.txt`` opens with the
# calibration's date (``calib_time: 17-Feb-2016 14:23:48``).
TEXT_KEYS = frozenset({"calib_time"})


def _read_calib(path: Path) -> dict[str, list[float]]:
    """``key: numbers`` lines (KITTI calibration files); the documented text keys skipped."""
    if not path.is_file():
        raise ConvertError(f"{path}: missing")
    out: dict[str, list[float]] = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if ":" not in line:
            continue
        key, _, rest = line.partition(":")
        if key.strip() in TEXT_KEYS:
            continue
        try:
            out[key.strip()] = [float(v) for v in rest.split()]
        except ValueError as exc:
            raise ConvertError(f"{path}:{n}: not numbers ({exc})") from exc
    return out


def _read_plain_matrix(path: Path, rows: int, cols: int) -> np.ndarray:
    if not path.is_file():
        raise ConvertError(f"{path}: missing")
    try:
        values = [float(v) for v in path.read_text().split()]
    except ValueError as exc:
        raise ConvertError(f"{path}: not numbers ({exc})") from exc
    return read_matrix(values, rows, cols, str(path))


def read_timestamps(path: Path) -> list[int]:
    """KITTI timestamps (``YYYY-MM-DD HH:MM:SS.nnnnnnnnn``, UTC) as Unix microseconds."""
    if not path.is_file():
        raise ConvertError(f"{path}: missing")
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line:
            continue
        try:
            day, frac = line.split(".") if "." in line else (line, "0")
            base = datetime.strptime(day, "%Y-%m-%d %H:%M:%S")
            us = int((frac + "000000")[:6])
            epoch = (base - datetime(1970, 1, 1)).total_seconds()
            out.append(int(epoch) * 1_000_000 + us)
        except ValueError as exc:
            raise ConvertError(f"{path}:{n}: bad timestamp {line!r}") from exc
    return out


def read_cam0_to_world(path: Path) -> dict[int, np.ndarray]:
    if not path.is_file():
        raise ConvertError(f"{path}: missing (data_poses/<sequence>/cam0_to_world.txt)")
    poses = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        vals = line.split()
        if not vals:
            continue
        if len(vals) != 17:
            raise ConvertError(f"{path}:{n}: expected a frame index and 16 numbers")
        poses[int(vals[0])] = read_matrix([float(v) for v in vals[1:]], 4, 4, f"{path}:{n}")
    return poses


def parse_frames(text: str) -> tuple[int, int]:
    try:
        a, b = (int(v) for v in text.split(":"))
    except ValueError as exc:
        raise ConvertError(f"--frames {text!r}: expected FIRST:LAST, e.g. 980:1058") from exc
    if b < a:
        raise ConvertError(f"--frames {text!r}: LAST before FIRST")
    return a, b


def convert_kitti360(
    root: Path,
    sequence: str,
    out: Path,
    frames: tuple[int, int],
    step: int = 1,
    cameras: tuple[str, ...] = ("image_00", "image_01"),
    lidar: bool = True,
    margin_s: float = 0.6,
    deskew: bool = True,
) -> tuple[Path, Dropped]:
    root, out = Path(root), Path(out)
    ensure_empty(out)
    if cameras[0] != "image_00":
        raise ConvertError("--cameras: image_00 (the posed camera) must come first")
    for cam in cameras:
        if cam not in ("image_00", "image_01"):
            raise ConvertError(f"--cameras {cam}: only the perspective image_00 and image_01")
    persp = _read_calib(root / "calibration" / "perspective.txt")
    to_pose = _read_calib(root / "calibration" / "calib_cam_to_pose.txt")
    where = "calibration/perspective.txt"

    def rect(idx: str) -> np.ndarray:
        return homogeneous(
            read_matrix(persp.get(f"R_rect_{idx}", []), 3, 3, f"{where} R_rect_{idx}")
        )

    T_pose_cam = {
        c: homogeneous(read_matrix(to_pose.get(c, []), 3, 4, f"calib_cam_to_pose.txt {c}"))
        for c in cameras
    }
    R00 = rect("00")
    T_ref_pose = R00 @ np.linalg.inv(T_pose_cam["image_00"])
    specs = []
    for cam in cameras:
        idx = cam[-2:]
        P = read_matrix(persp.get(f"P_rect_{idx}", []), 3, 4, f"{where} P_rect_{idx}")
        size = persp.get(f"S_rect_{idx}")
        if not size or len(size) != 2:
            raise ConvertError(f"{where}: S_rect_{idx} missing")
        T = T_ref_pose @ T_pose_cam[cam] @ np.linalg.inv(rect(idx))
        specs.append(CameraSpec(sensor_id(cam), int(size[0]), int(size[1]), P[:, :3], T))
    lidars = []
    if lidar:
        T_velo_cam0 = homogeneous(
            _read_plain_matrix(root / "calibration" / "calib_cam_to_velo.txt", 3, 4)
        )
        lidars.append(LidarSpec("velodyne", R00 @ np.linalg.inv(T_velo_cam0)))

    poses = read_cam0_to_world(root / "data_poses" / sequence / "cam0_to_world.txt")
    raw2d = root / "data_2d_raw" / sequence
    raw3d = root / "data_3d_raw" / sequence
    stamps = {c: read_timestamps(raw2d / c / "timestamps.txt") for c in cameras}
    if lidar:
        stamps["velodyne"] = read_timestamps(raw3d / "velodyne_points" / "timestamps.txt")
    first, last = frames
    keep = range(first, last + 1, max(1, step))
    dropped = Dropped()
    manifest = make_manifest(f"kitti360-{sequence}-{first}-{last}", sequence[:64], "image_00",
                             specs, lidars)  # fmt: skip
    # The trajectory reaches past the frames by the offset bound and a little more: a
    # reader drops frames whose t ± bound leaves it.
    ref_t = stamps["image_00"]
    if first >= len(ref_t):
        raise ConvertError(f"--frames {first}:{last}: image_00 has {len(ref_t)} timestamps")
    lo = ref_t[first] - int(margin_s * 1e6)
    hi = ref_t[min(last, len(ref_t) - 1)] + int(margin_s * 1e6)
    traj_t, traj_T = [], []
    for k, T_w in sorted(poses.items()):
        if k < len(ref_t) and lo <= ref_t[k] <= hi:
            traj_t.append(ref_t[k])
            traj_T.append(T_w)
    writer = LogWriter(out, manifest)
    samples = trajectory(traj_t, traj_T)
    writer.set_trajectory(samples)
    traj = Trajectory(samples.t_us, samples.translations, samples.quats_wxyz)
    for spec in specs:
        folder = raw2d / spec.id / "data_rect"
        for k in keep:
            if k not in poses:
                dropped.add(spec.id, "no pose in cam0_to_world.txt")
                continue
            path = folder / f"{k:010d}.png"
            if not path.is_file() or k >= len(stamps[spec.id]):
                dropped.add(spec.id, "image or timestamp missing")
                continue
            with Image.open(path) as im:
                image = np.asarray(im.convert("RGB"))
            if image.shape[:2] != (spec.height, spec.width):
                raise ConvertError(f"{path}: {image.shape[1]}x{image.shape[0]}, S_rect says "
                                   f"{spec.width}x{spec.height}")  # fmt: skip
            writer.add_camera_frame(spec.id, stamps[spec.id][k], image)
    if lidar:
        folder = raw3d / "velodyne_points" / "data"
        for k in keep:
            if k not in poses:
                dropped.add("velodyne", "no pose in cam0_to_world.txt")
                continue
            path = folder / f"{k:010d}.bin"
            if not path.is_file() or k >= len(stamps["velodyne"]):
                dropped.add("velodyne", "scan or timestamp missing")
                continue
            raw = np.fromfile(path, dtype="<f4")
            if raw.size % 4:
                raise ConvertError(f"{path}: size is not a multiple of 4 float32")
            points = raw.reshape(-1, 4)
            if deskew:
                stamp = float(traj.time_s(stamps["velodyne"][k]))
                dt = azimuth_times(points, VELODYNE_SPIN_HZ, clockwise=True)
                points = deskew_sweep(points, dt, traj, stamp, lidars[0].T_ref_s)
            writer.add_lidar_frame("velodyne", stamps["velodyne"][k], points)
        dropped.note(
            "velodyne: sweeps deskewed to their stamps (clockwise, 10 Hz, stamped facing forward)"
            if deskew
            else "velodyne: sweeps kept raw (--no-deskew)"
        )
    return writer.close(), dropped
