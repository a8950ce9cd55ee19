"""``soac synth``: write a synthetic drive log of the procedural street, with ground truth.

Each sensor has its own clock: a frame captured at reference-clock time ``τ`` is stamped
``τ - δ_s``; its pose is ``T_world_ref(τ) · T_ref_s`` through the same interpolated
trajectory the log carries, so the log is self-consistent to the letter of the spec.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from soac.geometry.camera import Pinhole
from soac.geometry.se3 import euler_xyz_to_rotmat, invert, make_transform
from soac.geometry.trajectory import Trajectory
from soac.log.drivelog import TrajectorySamples
from soac.log.poses import matrix_to_pose
from soac.log.schema import CameraSensor, Intrinsics, LidarSensor, Manifest, SensorPose
from soac.log.writer import LogWriter
from soac.synth import rig
from soac.synth.motion import body_motion
from soac.synth.raycast import cast_camera, cast_rays
from soac.synth.scene import Scene, build_street
from soac.synth.shading import albedo, shade

T0_US = 1_700_000_000_000_000
TRAJECTORY_RATE_HZ = 100.0
TRAJECTORY_MARGIN_S = 1.0


@dataclass(frozen=True)
class SynthConfig:
    """What ``soac synth`` makes."""

    cameras: int = 3
    """Number of cameras: 3 (front and front diagonals) or 5 (plus sides), 1 to 5 allowed."""
    lidar: bool = True
    """Add the spinning 32-beam LiDAR."""
    frames: int = 40
    """Frames per sensor."""
    width: int = 320
    """Image width in pixels."""
    height: int = 192
    """Image height in pixels."""
    motion: str = "curve"
    """``curve`` (speed and heading change) or ``straight`` (constant speed, degenerate)."""
    dynamic: bool = False
    """Add moving cars (with their masks, unless ``masks`` is off)."""
    masks: bool = True
    """Write the moving cars' masks; off, a dynamic scene reaches calibration unfiltered."""
    seed: int = 0
    """Seeds the street, the rig's small mount deviations, the clocks and the motion."""
    rate_hz: float = 10.0
    """Frame rate of every sensor."""
    supersample: int = 2
    """Rays per pixel along each axis (anti-aliasing)."""
    lidar_noise_m: float = 0.01
    """Standard deviation of LiDAR range noise."""
    offset_ms: tuple[float, float] = (15.0, 60.0)
    """Range of the magnitude of ground-truth time offsets of non-reference sensors."""
    exposure_spread: float = 0.0
    """Each camera but the reference records at a gain drawn from ``[1 - s, 1 + s]``, as
    cameras with their own auto-exposure do; 0 gives every camera the same exposure."""


@dataclass
class SensorTruth:
    T_ref_s: torch.Tensor
    offset_us: int
    capture_s: np.ndarray
    """Reference-clock capture times relative to the first reference frame."""


def _offsets(cfg: SynthConfig, ids: list[str], rng: np.random.Generator) -> dict[str, int]:
    out = {ids[0]: 0}
    for sid in ids[1:]:
        mag = rng.uniform(*cfg.offset_ms)
        out[sid] = round(rng.choice([-1.0, 1.0]) * mag * 1000.0)
    return out


def _trajectory(cfg: SynthConfig, T_body_ref: torch.Tensor, duration_s: float) -> TrajectorySamples:
    n = round((duration_s + 2 * TRAJECTORY_MARGIN_S) * TRAJECTORY_RATE_HZ) + 1
    rel = -TRAJECTORY_MARGIN_S + np.arange(n) / TRAJECTORY_RATE_HZ
    pos, yaw = body_motion(cfg.motion, rel, cfg.seed)
    R_wb = euler_xyz_to_rotmat(
        torch.stack(
            [
                torch.zeros(n, dtype=torch.float64),
                torch.zeros(n, dtype=torch.float64),
                torch.rad2deg(torch.from_numpy(yaw)),
            ],
            -1,
        )
    )
    T_wb = make_transform(R_wb, torch.from_numpy(pos))
    T_wr = T_wb @ T_body_ref
    poses = [matrix_to_pose(T, 0.0) for T in T_wr]
    t_us = T0_US + np.round(rel * 1e6).astype(np.int64)
    return TrajectorySamples(
        t_us, np.array([p.translation for p in poses]), np.array([p.rotation for p in poses])
    )


def render_camera(
    scene: Scene,
    t_scene_s: float,
    T_world_cam: torch.Tensor,
    cam: Pinhole,
    supersample: int,
    gain: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """``(H, W, 3)`` uint8 image (radiance times ``gain``, clipped) and ``(H, W)`` bool mask
    of moving objects."""
    fine = cam.scaled(supersample)
    T = T_world_cam.to(torch.float32)
    hits = cast_camera(scene, t_scene_s, T[:3, :3], T[:3, 3], fine)
    d = cam.directions(fine.pixel_grid()) @ T[:3, :3].T
    rgb = shade(scene, hits, d).reshape(fine.height, fine.width, 3)
    pool = torch.nn.functional.avg_pool2d
    img = pool(rgb.permute(2, 0, 1)[None], supersample)[0].permute(1, 2, 0)
    dyn = torch.zeros(hits.box.shape, dtype=torch.float32)
    solid = hits.box >= 0
    dyn[solid] = scene.dynamic[hits.box[solid]].to(torch.float32)
    cover = pool(dyn[None, None], supersample)[0, 0]
    # One pixel of margin: edge pixels blend the moving object with the background.
    mask = torch.nn.functional.max_pool2d(cover[None, None], 3, 1, 1)[0, 0] > 0
    return (img * gain * 255).round().clamp(0, 255).to(torch.uint8).numpy(), mask.numpy()


def exposure_gains(cfg: SynthConfig, ids: list[str]) -> dict[str, float]:
    """Each sensor's image gain: 1 for the reference (``ids[0]``), else drawn from
    ``[1 - exposure_spread, 1 + exposure_spread]``."""
    if not 0.0 <= cfg.exposure_spread < 1.0:
        raise ValueError(f"exposure_spread must be in [0, 1), got {cfg.exposure_spread}")
    rng = np.random.default_rng(cfg.seed + 2)
    s = cfg.exposure_spread
    drawn = rng.uniform(1.0 - s, 1.0 + s, len(ids))
    return {sid: 1.0 if i == 0 else float(drawn[i]) for i, sid in enumerate(ids)}


def render_depth(
    scene: Scene, t_scene_s: float, T_world_cam: torch.Tensor, cam: Pinhole
) -> np.ndarray:
    """``(H, W)`` z-depth at pixel centres (inf on sky); the generator's own ground truth."""
    T = T_world_cam.to(torch.float32)
    hits = cast_camera(scene, t_scene_s, T[:3, :3], T[:3, 3], cam)
    return hits.t.numpy()


def scan_lidar(
    scene: Scene,
    t_scene_s: float,
    T_world_lidar: torch.Tensor,
    noise_m: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """``(N, 4)`` float32 points in the LiDAR frame with albedo-luminance intensity."""
    T = T_world_lidar.to(torch.float32)
    dirs = rig.lidar_directions().to(torch.float32)
    hits = cast_rays(scene, t_scene_s, T[:3, 3], dirs @ T[:3, :3].T, rig.LIDAR_MAX_RANGE)
    keep = (hits.box != -2) & (hits.t < rig.LIDAR_MAX_RANGE)
    rng_m = hits.t[keep].numpy() + rng.normal(0.0, noise_m, int(keep.sum()))
    a = albedo(scene, hits)[keep]
    lum = (0.299 * a[:, 0] + 0.587 * a[:, 1] + 0.114 * a[:, 2]).numpy()
    pts = dirs[keep].numpy() * rng_m[:, None]
    return np.concatenate([pts, lum[:, None]], axis=1).astype(np.float32)


@dataclass
class SynthLog:
    """What was written, with what the tests need to re-cast the scene."""

    root: Path
    scene: Scene
    manifest: Manifest


def generate(
    out: Path, cfg: SynthConfig, progress: Callable[[str, int, int], None] | None = None
) -> SynthLog:
    """Write a drive log to the new folder ``out``."""
    if not 1 <= cfg.cameras <= len(rig.CAMERA_MOUNTS_5):
        raise ValueError(f"cameras must be 1 to {len(rig.CAMERA_MOUNTS_5)}, got {cfg.cameras}")
    if cfg.frames < 2:
        raise ValueError(f"frames must be at least 2, got {cfg.frames}")
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"{out}: already exists and is not empty")
    rng = np.random.default_rng(cfg.seed)
    mounts = list(rig.CAMERA_MOUNTS_5[: cfg.cameras]) + ([rig.LIDAR_MOUNT] if cfg.lidar else [])
    T_body = {m.id: rig.mount_transform(m, rng.uniform(-1.0, 1.0, 3)) for m in mounts}
    ids = [m.id for m in mounts]
    ref = ids[0]
    # Its own generator, so that a spread changes the images and nothing else of the log.
    gains = exposure_gains(cfg, ids)
    T_body_ref = T_body[ref]
    offsets = _offsets(cfg, ids, rng)
    period = 1.0 / cfg.rate_hz
    truths: dict[str, SensorTruth] = {}
    for sid in ids:
        phase = 0.0 if sid == ref else rng.uniform(0.0, 0.03)
        capture = phase + np.arange(cfg.frames) * period
        truths[sid] = SensorTruth(invert(T_body_ref) @ T_body[sid], offsets[sid], capture)
    duration = max(float(t.capture_s[-1]) for t in truths.values())
    samples = _trajectory(cfg, T_body_ref, duration)
    traj = Trajectory(samples.t_us, samples.translations, samples.quats_wxyz)
    xs = samples.translations[:, 0]
    scene = build_street(
        cfg.seed, float(xs.min()) - 30.0, float(xs.max()) + 120.0, dynamic=cfg.dynamic
    )

    f = rig.focal_for(cfg.width)
    sensors: list[CameraSensor | LidarSensor] = []
    gt: dict[str, SensorPose] = {}
    for m in mounts:
        pose = matrix_to_pose(truths[m.id].T_ref_s, truths[m.id].offset_us * 1e-6)
        if m.id == ref:
            pose = SensorPose.identity()
        else:
            gt[m.id] = pose
        if m.kind == "camera":
            sensors.append(
                CameraSensor(
                    id=m.id,
                    type="camera",
                    width=cfg.width,
                    height=cfg.height,
                    intrinsics=Intrinsics(
                        fx=f, fy=f, cx=(cfg.width - 1) / 2, cy=(cfg.height - 1) / 2
                    ),
                    distortion=None,
                    prior=pose,
                )
            )
        else:
            sensors.append(LidarSensor(id=m.id, type="lidar", prior=pose))
    manifest = Manifest(
        format="soac.drive-log",
        version=1,
        name=f"synth-{cfg.motion}-s{cfg.seed}",
        vehicle_id=f"synth-{cfg.seed:04d}",
        reference_sensor=ref,
        sensors=sensors,
        ground_truth=gt,
    )
    writer = LogWriter(out, manifest)
    writer.set_trajectory(samples)

    first_ref_us = T0_US
    total = sum(cfg.frames for _ in mounts)
    done = 0
    noise_rng = np.random.default_rng(cfg.seed + 1)
    for m in mounts:
        truth = truths[m.id]
        tau_rel = torch.from_numpy(truth.capture_s + (first_ref_us - traj.origin_us) * 1e-6)
        T_world_s = traj(tau_rel) @ truth.T_ref_s
        cam = Pinhole(f, f, (cfg.width - 1) / 2, (cfg.height - 1) / 2, cfg.width, cfg.height)
        for k in range(cfg.frames):
            capture_us = first_ref_us + round(truth.capture_s[k] * 1e6)
            stamp = capture_us - truth.offset_us
            t_scene = float(truth.capture_s[k])
            if m.kind == "camera":
                img, mask = render_camera(
                    scene, t_scene, T_world_s[k], cam, cfg.supersample, gains[m.id]
                )
                writer.add_camera_frame(
                    m.id, stamp, img, mask if cfg.dynamic and cfg.masks else None
                )
            else:
                pts = scan_lidar(scene, t_scene, T_world_s[k], cfg.lidar_noise_m, noise_rng)
                writer.add_lidar_frame(m.id, stamp, pts)
            done += 1
            if progress is not None:
                progress(m.id, done, total)
    writer.close()
    return SynthLog(out, scene, manifest)
