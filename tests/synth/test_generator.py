"""The synthetic log is self-consistent: LiDAR, images, clocks and ground truth agree."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from soac.calibration import Calibration
from soac.log import DriveLog, read_log, validate_log
from soac.log.poses import pinhole, pose_to_matrix
from soac.perturb import perturb_manifest
from soac.preview import project_lidar
from soac.summary import summarize
from soac.synth import SynthConfig, SynthLog, generate
from soac.synth.generator import render_depth

CFG = SynthConfig(cameras=3, lidar=True, frames=5, width=160, height=96, seed=3)


@pytest.fixture(scope="module")
def synth(tmp_path_factory: pytest.TempPathFactory) -> tuple[SynthLog, DriveLog]:
    out = generate(tmp_path_factory.mktemp("synth") / "log", CFG)
    return out, read_log(out.root)


def _depth_agreement(
    synth: SynthLog, log: DriveLog, calib: Calibration, cam_id: str, k: int
) -> float:
    """Fraction of LiDAR points whose camera depth matches the scene's true depth map."""
    gt = log.ground_truth()
    assert gt is not None
    traj = log.trajectory
    t_cam = traj.time_s(log.frames[cam_id][k].t_us) + gt[cam_id].time_offset_s
    T_world_cam = traj(t_cam) @ pose_to_matrix(gt[cam_id])
    cam = pinhole(log.camera(cam_id))
    # The scene clock starts at the first reference frame's capture.
    t_scene = float(t_cam - traj.time_s(log.frames[log.reference][0].t_us))
    depth = render_depth(synth.scene, t_scene, T_world_cam, cam)
    proj = project_lidar(log, calib, cam_id, k)
    u = np.clip(np.round(proj.uv[:, 0]).astype(int), 0, cam.width - 1)
    v = np.clip(np.round(proj.uv[:, 1]).astype(int), 0, cam.height - 1)
    true = depth[v, u]
    ok = np.abs(true - proj.depth) < 0.03 * proj.depth + 0.05
    assert proj.depth.size > 200
    return float(ok.mean())


def _intensity_correlation(log: DriveLog, calib: Calibration, cam_id: str, k: int) -> float:
    """Correlation of LiDAR intensity (surface albedo) with image brightness under it."""
    proj = project_lidar(log, calib, cam_id, k)
    cam = pinhole(log.camera(cam_id))
    img = log.load_image(cam_id, k).astype(np.float64).mean(axis=2)
    u = np.round(proj.uv[:, 0]).astype(int).clip(0, cam.width - 1)
    v = np.round(proj.uv[:, 1]).astype(int).clip(0, cam.height - 1)
    return float(np.corrcoef(img[v, u], proj.intensity)[0, 1])


def _perturbed(log: DriveLog, seed: int) -> Calibration:
    """Priors of the paper's protocol (5°, 0.5 m, 100 ms per axis) for ``log``."""
    manifest = perturb_manifest(log.manifest, 5.0, 0.5, 100.0, seed=seed)
    return {s.id: s.prior for s in manifest.sensors}


def test_log_is_valid_with_ground_truth(synth: tuple[SynthLog, DriveLog]) -> None:
    out, log = synth
    assert validate_log(out.root).ok
    gt = log.ground_truth()
    assert gt is not None and set(gt) == {
        "cam_front",
        "cam_front_left",
        "cam_front_right",
        "lidar_top",
    }
    offsets_ms = [abs(gt[s].time_offset_s) * 1e3 for s in gt if s != "cam_front"]
    assert all(15 <= o <= 60 for o in offsets_ms)
    assert gt["cam_front"].is_identity()
    # Each sensor stamps on its own clock: stamps differ from the reference's.
    assert log.frames["lidar_top"][0].t_us != log.frames["cam_front"][0].t_us


@pytest.mark.parametrize("cam_id", ["cam_front", "cam_front_left", "cam_front_right"])
def test_lidar_lands_on_the_surfaces_it_hit(synth: tuple[SynthLog, DriveLog], cam_id: str) -> None:
    out, log = synth
    gt = log.ground_truth()
    assert gt is not None
    perturbed = _perturbed(log, seed=1)
    for k in (1, 3):
        good = _depth_agreement(out, log, gt, cam_id, k)
        bad = _depth_agreement(out, log, perturbed, cam_id, k)
        assert good > 0.9, (cam_id, k, good)
        assert bad < good - 0.25, (cam_id, k, good, bad)


def test_time_offset_convention(synth: tuple[SynthLog, DriveLog]) -> None:
    """Shifting only the LiDAR's offset by 60 ms (about 0.5 m of travel) breaks agreement."""
    out, log = synth
    gt = log.ground_truth()
    assert gt is not None
    shifted = dict(gt)
    lid = gt["lidar_top"]
    shifted["lidar_top"] = lid.model_copy(update={"time_offset_s": lid.time_offset_s + 0.06})
    good = _depth_agreement(out, log, gt, "cam_front", 2)
    bad = _depth_agreement(out, log, shifted, "cam_front", 2)
    assert good > 0.9
    assert bad < good - 0.15


@pytest.mark.parametrize("cam_id", ["cam_front", "cam_front_left", "cam_front_right"])
def test_images_agree_with_lidar_intensity(synth: tuple[SynthLog, DriveLog], cam_id: str) -> None:
    """The image's brightness under each LiDAR point follows the surface it hit."""
    _, log = synth
    gt = log.ground_truth()
    assert gt is not None
    perturbed = _perturbed(log, seed=2)
    good = _intensity_correlation(log, gt, cam_id, 2)
    bad = _intensity_correlation(log, perturbed, cam_id, 2)
    # Shading scales the albedo per face, so the correlation is well below 1 even when exact.
    assert good > 0.45, good
    assert bad < good - 0.25, (good, bad)


def test_motion_kinds(tmp_path: Path) -> None:
    small = dict(cameras=1, lidar=False, frames=30, width=32, height=16, supersample=1)
    curve = read_log(generate(tmp_path / "c", SynthConfig(motion="curve", **small)).root)
    straight = read_log(generate(tmp_path / "s", SynthConfig(motion="straight", **small)).root)
    sc, ss = summarize(curve), summarize(straight)
    assert sc.speed_variation > 0.05
    assert sc.heading_change_deg > 1.0
    assert ss.speed_variation < 1e-3
    assert ss.heading_change_deg < 1e-3


def test_dynamic_cars_are_masked(tmp_path: Path) -> None:
    cfg = SynthConfig(cameras=3, lidar=False, frames=6, width=96, height=64, dynamic=True, seed=5)
    log = read_log(generate(tmp_path / "d", cfg).root)
    assert all(f.mask for frames in log.frames.values() for f in frames)
    masked = [int(log.load_mask(c.id, k).sum()) for c in log.manifest.cameras for k in range(6)]
    assert max(masked) > 20
    assert min(masked) < max(masked)


def test_five_cameras(tmp_path: Path) -> None:
    cfg = SynthConfig(cameras=5, lidar=True, frames=2, width=48, height=32, supersample=1)
    log = read_log(generate(tmp_path / "five", cfg).root)
    assert [c.id for c in log.manifest.cameras][3:] == ["cam_side_left", "cam_side_right"]


def test_refuses_non_empty_output(tmp_path: Path) -> None:
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "f").write_text("keep")
    with pytest.raises(FileExistsError):
        generate(tmp_path / "x", SynthConfig(frames=2, width=32, height=16))
    assert (tmp_path / "x" / "f").read_text() == "keep"


def test_exposure_spread_scales_each_camera_but_the_reference(tmp_path: Path) -> None:
    small = dict(cameras=3, lidar=True, frames=2, width=48, height=32, supersample=1, seed=7)
    plain = read_log(generate(tmp_path / "plain", SynthConfig(**small)).root)
    spread = read_log(generate(tmp_path / "spread", SynthConfig(exposure_spread=0.3, **small)).root)
    ref = plain.reference
    ratios = {}
    for cam in plain.manifest.cameras:
        a = plain.load_image(cam.id, 1).astype(float)
        b = spread.load_image(cam.id, 1).astype(float)
        unclipped = (b < 250) & (a > 20)
        ratios[cam.id] = float(np.median(b[unclipped] / a[unclipped]))
    assert ratios[ref] == 1.0
    others = [r for cid, r in ratios.items() if cid != ref]
    assert all(0.7 - 0.02 <= r <= 1.3 + 0.02 for r in others), ratios
    assert all(abs(r - 1.0) > 0.01 for r in others), ratios
    assert abs(others[0] - others[1]) > 0.01, ratios
    # Only the images change: the scans, the trajectory and the truth are those of the plain log.
    lidar = next(s.id for s in plain.manifest.sensors if s.type == "lidar")
    assert np.array_equal(plain.load_points(lidar, 0), spread.load_points(lidar, 0))
    assert plain.manifest.ground_truth == spread.manifest.ground_truth
    with pytest.raises(ValueError, match="exposure_spread"):
        generate(tmp_path / "bad", SynthConfig(exposure_spread=1.0, **small))
    assert not (tmp_path / "bad").exists()
