"""Writing drive logs in the spec's layout."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from soac.log.csvfile import CAMERA_HEADERS, LIDAR_HEADER, TRAJECTORY_HEADER, write_csv
from soac.log.drivelog import DriveLog, Frame, TrajectorySamples
from soac.log.schema import CameraSensor, Manifest


def manifest_json(manifest: Manifest) -> dict[str, Any]:
    """The manifest as the spec writes it (optional top-level fields left out when unset)."""
    data = manifest.model_dump(mode="json")
    for key in ("vehicle_id", "ground_truth"):
        if data.get(key) is None:
            data.pop(key, None)
    return data


def write_manifest(root: Path, manifest: Manifest) -> None:
    (root / "manifest.json").write_text(json.dumps(manifest_json(manifest), indent=2) + "\n")


def write_trajectory(root: Path, samples: TrajectorySamples) -> None:
    rows = [
        [int(t), *(float(v) for v in p), *(float(v) for v in q)]
        for t, p, q in zip(samples.t_us, samples.translations, samples.quats_wxyz, strict=True)
    ]
    write_csv(root / "trajectory.csv", TRAJECTORY_HEADER, rows)


def write_frames(root: Path, sensor_id: str, is_camera: bool, frames: list[Frame]) -> None:
    frames = sorted(frames, key=lambda f: f.t_us)
    if is_camera:
        with_mask = any(f.mask for f in frames)
        header = CAMERA_HEADERS[1] if with_mask else CAMERA_HEADERS[0]
        rows: list[list[object]] = [
            [f.t_us, f.path, f.mask or ""] if with_mask else [f.t_us, f.path] for f in frames
        ]
    else:
        header = LIDAR_HEADER
        rows = [[f.t_us, f.path] for f in frames]
    write_csv(root / "sensors" / sensor_id / "frames.csv", header, rows)


class LogWriter:
    """Builds a drive log frame by frame; ``close()`` writes the CSVs and the manifest."""

    def __init__(self, root: Path, manifest: Manifest) -> None:
        self.root = Path(root)
        self.manifest = manifest
        self.root.mkdir(parents=True, exist_ok=True)
        self.frames: dict[str, list[Frame]] = {s.id: [] for s in manifest.sensors}
        self.samples: TrajectorySamples | None = None
        for s in manifest.sensors:
            (self.root / "sensors" / s.id).mkdir(parents=True, exist_ok=True)

    def set_trajectory(self, samples: TrajectorySamples) -> None:
        self.samples = samples

    def add_camera_frame(
        self,
        sensor_id: str,
        t_us: int,
        image: np.ndarray,
        mask: np.ndarray | None = None,
        fmt: str = "png",
    ) -> Frame:
        """``image``: ``(H, W, 3)`` or ``(H, W)`` uint8; ``mask``: ``(H, W)``, True = ignore."""
        cam = self.manifest.sensor(sensor_id)
        if not isinstance(cam, CameraSensor):
            raise KeyError(f"{sensor_id!r} is not a camera of this log")
        if image.dtype != np.uint8 or image.shape[:2] != (cam.height, cam.width):
            raise ValueError(
                f"{sensor_id}: image must be uint8 of {cam.height}x{cam.width}, "
                f"got {image.dtype} {image.shape}"
            )
        sensor_dir = self.root / "sensors" / sensor_id
        ext = "jpg" if fmt == "jpeg" else fmt
        rel = f"images/{t_us}.{ext}"
        (sensor_dir / "images").mkdir(exist_ok=True)
        Image.fromarray(image).save(
            sensor_dir / rel, quality=95
        ) if ext == "jpg" else Image.fromarray(image).save(sensor_dir / rel, compress_level=1)
        mrel = None
        if mask is not None:
            mrel = f"masks/{t_us}.png"
            (sensor_dir / "masks").mkdir(exist_ok=True)
            Image.fromarray(mask.astype(np.uint8) * 255).save(sensor_dir / mrel)
        frame = Frame(t_us, rel, mrel)
        self.frames[sensor_id].append(frame)
        return frame

    def add_lidar_frame(
        self, sensor_id: str, t_us: int, points: np.ndarray, fmt: str = "npy"
    ) -> Frame:
        """``points`` is ``(N, 3)`` or ``(N, 4)`` in the LiDAR frame."""
        if points.ndim != 2 or points.shape[1] not in (3, 4):
            raise ValueError(f"{sensor_id}: points must be (N, 3) or (N, 4), got {points.shape}")
        sensor_dir = self.root / "sensors" / sensor_id
        (sensor_dir / "points").mkdir(exist_ok=True)
        pts = np.ascontiguousarray(points, dtype=np.float32)
        if fmt == "bin":
            if pts.shape[1] == 3:
                pts = np.concatenate([pts, np.zeros((len(pts), 1), np.float32)], axis=1)
            rel = f"points/{t_us}.bin"
            pts.astype("<f4").tofile(sensor_dir / rel)
        else:
            rel = f"points/{t_us}.npy"
            np.save(sensor_dir / rel, pts, allow_pickle=False)
        frame = Frame(t_us, rel)
        self.frames[sensor_id].append(frame)
        return frame

    def close(self) -> Path:
        if self.samples is None:
            raise ValueError("LogWriter: the trajectory was never set")
        write_trajectory(self.root, self.samples)
        for s in self.manifest.sensors:
            write_frames(self.root, s.id, isinstance(s, CameraSensor), self.frames[s.id])
        write_manifest(self.root, self.manifest)
        return self.root


def copy_log(log: DriveLog, dest: Path, manifest: Manifest | None = None) -> Path:
    """Write ``log`` to the new folder ``dest`` (optionally with another manifest).

    Only what the log's frames name is copied, so the copy is a clean log of the spec.
    """
    dest = Path(dest)
    if dest.exists() and any(dest.iterdir()):
        raise FileExistsError(f"{dest}: already exists and is not empty")
    manifest = manifest or log.manifest
    dest.mkdir(parents=True, exist_ok=True)
    for s in manifest.sensors:
        src_dir = log.sensor_dir(s.id)
        dst_dir = dest / "sensors" / s.id
        for f in log.frames[s.id]:
            for rel in (f.path, f.mask):
                if rel:
                    target = dst_dir / rel
                    target.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(src_dir / rel, target)
        write_frames(dest, s.id, isinstance(s, CameraSensor), log.frames[s.id])
    write_trajectory(dest, log.trajectory_samples)
    write_manifest(dest, manifest)
    return dest
