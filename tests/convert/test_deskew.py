"""Deskewing a spinning LiDAR's sweep: a synthetic sweep fired while the car moves and turns."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from soac.convert.deskew import azimuth_times, deskew_sweep
from soac.geometry.se3 import invert, make_transform
from soac.geometry.trajectory import Trajectory

SPIN_HZ = 10.0


def _turning_drive() -> Trajectory:
    """10 m/s along x while yawing at 0.5 rad/s, sampled at 10 Hz for 1 s."""
    t = np.arange(11) * 0.1
    yaw = 0.5 * t
    xyz = np.stack([10.0 * t, 0.5 * t**2, np.zeros_like(t)], axis=1)
    q = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], axis=1)
    return Trajectory((t * 1e6).round().astype(np.int64), xyz, q)


def _lidar_to_ref() -> np.ndarray:
    """A LiDAR 1.7 m up and 0.3 m back, turned a little, x forward."""
    c, s = np.cos(0.05), np.sin(0.05)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [-0.3, 0.0, 1.7]
    return T


def _sweep(traj: Trajectory, stamp: float, T_ref_l: np.ndarray, world: np.ndarray):
    """What a clockwise head stamped facing forward measures of ``world`` points: each
    point is seen in the LiDAR frame of the moment the head faces it."""
    T = torch.as_tensor(T_ref_l)

    def lidar_frame(times: np.ndarray) -> np.ndarray:
        R, t = traj.rotation_translation(torch.as_tensor(times), extrapolate=True)
        T_w_l = make_transform(R, t) @ T
        p = torch.as_tensor(world)
        inv = invert(T_w_l)
        return ((inv[:, :3, :3] @ p[..., None]).squeeze(-1) + inv[:, :3, 3]).numpy()

    dt = np.zeros(len(world))
    for _ in range(20):  # the firing time depends on where the moving head sees the point
        dt = azimuth_times(lidar_frame(stamp + dt), SPIN_HZ, clockwise=True)
    return lidar_frame(stamp + dt), lidar_frame(np.full(len(world), stamp)), dt


def test_a_moving_turning_sweep_is_brought_to_its_stamp() -> None:
    traj = _turning_drive()
    T_ref_l = _lidar_to_ref()
    rng = np.random.default_rng(0)
    az = rng.uniform(-np.pi, np.pi, 4000)
    r = rng.uniform(4.0, 30.0, 4000)
    stamp = 0.5
    # Static points around the car's position at the stamp, off the seam behind it.
    centre = traj(torch.tensor([stamp], dtype=torch.float64))[0, :3, 3].numpy()
    world = np.stack([r * np.cos(az), r * np.sin(az), rng.uniform(-1.5, 3.0, 4000)], 1) + centre
    raw, truth, dt = _sweep(traj, stamp, T_ref_l, world)
    away_from_seam = np.abs(np.abs(dt) - 0.5 / SPIN_HZ) > 0.01 / SPIN_HZ
    raw, truth, dt = raw[away_from_seam], truth[away_from_seam], dt[away_from_seam]

    before = np.linalg.norm(raw - truth, axis=1)
    assert before.max() > 0.4  # half a turn at 10 m/s: half a metre behind the car
    fixed = deskew_sweep(raw.astype(np.float32), dt, traj, stamp, T_ref_l)
    after = np.linalg.norm(fixed - truth, axis=1)
    assert after.max() < 2e-3

    # The times themselves come from the azimuth of the raw points, as a converter has them.
    again = deskew_sweep(raw.astype(np.float32), azimuth_times(raw, SPIN_HZ), traj, stamp,
                         T_ref_l)  # fmt: skip
    assert np.linalg.norm(again - truth, axis=1).max() < 2e-3
    # The other spin direction moves points the wrong way: worse than not deskewing.
    wrong = deskew_sweep(raw.astype(np.float32), azimuth_times(raw, SPIN_HZ, clockwise=False),
                         traj, stamp, T_ref_l)  # fmt: skip
    assert np.median(np.linalg.norm(wrong - truth, axis=1)) > np.median(before)


def test_sweeps_at_the_trajectory_ends_continue_its_motion() -> None:
    traj = _turning_drive()
    T_ref_l = _lidar_to_ref()
    world = np.array([[-10.0, 0.5, 0.0], [0.0, 10.0, 0.0], [0.0, -10.0, 0.0]])
    raw, truth, dt = _sweep(traj, 0.0, T_ref_l, world)  # the first sample: half the sweep before
    fixed = deskew_sweep(raw.astype(np.float32), dt, traj, 0.0, T_ref_l)
    assert np.linalg.norm(fixed - truth, axis=1).max() < 0.02  # the first segment's motion


def test_azimuth_times_and_errors() -> None:
    ahead_left_right_behind = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [-1.0, 1e-6, 0]])
    dt = azimuth_times(ahead_left_right_behind, SPIN_HZ)
    assert dt == pytest.approx([0.0, -0.025, 0.025, -0.05], abs=1e-6)
    with pytest.raises(ValueError, match="spin_hz"):
        azimuth_times(ahead_left_right_behind, 0.0)
    with pytest.raises(ValueError, match="points"):
        azimuth_times(np.zeros(3), SPIN_HZ)
    with pytest.raises(ValueError, match="do not match"):
        deskew_sweep(np.zeros((3, 3), np.float32), np.zeros(2), _turning_drive(), 0.5, np.eye(4))
