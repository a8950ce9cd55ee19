"""Small drive logs: written directly with the writer, for tests that need no rendering, or
rendered by ``soac synth`` with perturbed priors."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from soac.log import DriveLog, LogWriter, Manifest, TrajectorySamples, copy_log, read_log
from soac.perturb import perturb_manifest
from soac.synth import SynthConfig, generate

T0 = 1_700_000_000_000_000
W, H = 32, 24


def manifest_dict() -> dict[str, Any]:
    return {
        "format": "soac.drive-log",
        "version": 1,
        "name": "tiny-log",
        "vehicle_id": "veh-001",
        "reference_sensor": "cam_front",
        "sensors": [
            {
                "id": "cam_front",
                "type": "camera",
                "width": W,
                "height": H,
                "intrinsics": {"fx": 30.0, "fy": 30.0, "cx": 15.5, "cy": 11.5},
                "distortion": None,
                "prior": {"translation": [0, 0, 0], "rotation": [1, 0, 0, 0], "time_offset_s": 0.0},
            },
            {
                "id": "cam_left",
                "type": "camera",
                "width": W,
                "height": H,
                "intrinsics": {"fx": 30.0, "fy": 30.0, "cx": 15.5, "cy": 11.5},
                "distortion": {"model": "opencv", "coeffs": [0.01, 0.0, 0.0, 0.0, 0.0]},
                "prior": {
                    "translation": [-0.5, 0.0, 0.0],
                    "rotation": [0.9238795, 0.0, -0.3826834, 0.0],
                    "time_offset_s": 0.01,
                },
            },
            {
                "id": "lidar_top",
                "type": "lidar",
                "prior": {
                    "translation": [0.0, -0.4, 0.3],
                    "rotation": [0.5, 0.5, -0.5, 0.5],
                    "time_offset_s": -0.02,
                },
            },
        ],
        "ground_truth": {
            "cam_left": {
                "translation": [-0.52, 0.01, 0.0],
                "rotation": [0.9238795, 0.0, -0.3826834, 0.0],
                "time_offset_s": 0.012,
            },
            "lidar_top": {
                "translation": [0.02, -0.41, 0.3],
                "rotation": [0.5, 0.5, -0.5, 0.5],
                "time_offset_s": -0.018,
            },
        },
    }


def write_tiny_log(root: Path, frames: int = 3, seed: int = 0, masks: bool = False) -> Path:
    """A valid log: 2 cameras and a LiDAR, ``frames`` frames each at 10 Hz, a 1 s margin."""
    rng = np.random.default_rng(seed)
    manifest = Manifest.model_validate(manifest_dict())
    writer = LogWriter(root, manifest)
    n = 30 + frames * 10
    t_us = T0 - 1_000_000 + np.arange(n) * 100_000 // 2
    xyz = np.stack([np.arange(n) * 0.5, np.zeros(n), np.zeros(n)], axis=1)
    quats = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    writer.set_trajectory(TrajectorySamples(t_us.astype(np.int64), xyz, quats))
    for k in range(frames):
        t = T0 + k * 100_000
        for cam in ("cam_front", "cam_left"):
            img = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
            mask = rng.random((H, W)) < 0.1 if masks else None
            writer.add_camera_frame(cam, t + (0 if cam == "cam_front" else 3000), img, mask)
        pts = rng.normal(0, 5, (50, 4)).astype(np.float32)
        writer.add_lidar_frame("lidar_top", t + 5000, pts)
    return writer.close()


def edit_manifest(root: Path, change: Any) -> None:
    path = root / "manifest.json"
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def perturbed_synthetic_log(
    root: Path,
    cfg: SynthConfig,
    error: tuple[float, float, float] = (5.0, 0.5, 100.0),
    seed: int = 0,
) -> DriveLog:
    """A synthetic log under ``root/clean`` and a copy under ``root/perturbed`` whose priors
    are off by ``error`` (degrees, metres, milliseconds per axis, random signs)."""
    clean = read_log(generate(root / "clean", cfg).root)
    manifest = perturb_manifest(clean.manifest, *error, seed=seed)
    return read_log(copy_log(clean, root / "perturbed", manifest))
