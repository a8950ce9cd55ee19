"""Interpolation of T_world_ref(t) and its gradient with respect to time."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import roma
import torch

from soac.geometry import Trajectory, TrajectoryCoverageError
from soac.geometry.se3 import quat_to_rotmat, rotation_angle_deg


def _trajectory(n: int = 6) -> tuple[Trajectory, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    t_us = 1_700_000_000_000_000 + np.cumsum(rng.integers(40_000, 60_000, n))
    xyz = np.cumsum(rng.normal(0, 0.5, (n, 3)), axis=0)
    q = roma.random_unitquat(n, dtype=torch.float64)
    # Keep consecutive rotations close, as a driving trajectory's are.
    rv = torch.cumsum(torch.from_numpy(rng.normal(0, 0.1, (n, 3))), 0)
    q = roma.quat_xyzw_to_wxyz(roma.rotvec_to_unitquat(rv)).numpy()
    return Trajectory(t_us, xyz, q), t_us, xyz, q


def test_interpolation_hits_the_samples() -> None:
    traj, t_us, xyz, q = _trajectory()
    T = traj(traj.time_s(t_us))
    np.testing.assert_allclose(T[:, :3, 3].numpy(), xyz, atol=1e-12)
    R = quat_to_rotmat(torch.from_numpy(q))
    assert float(rotation_angle_deg(T[:, :3, :3], R).max()) < 1e-6


def test_translation_is_linear_and_rotation_is_slerp() -> None:
    traj, t_us, xyz, q = _trajectory()
    for alpha in (0.25, 0.5, 0.9):
        t = traj.time_s(t_us[2]) * (1 - alpha) + traj.time_s(t_us[3]) * alpha
        R, p = traj.rotation_translation(t)
        np.testing.assert_allclose(p.numpy(), xyz[2] * (1 - alpha) + xyz[3] * alpha, atol=1e-12)
        q0 = roma.quat_wxyz_to_xyzw(torch.from_numpy(q[2]))
        q1 = roma.quat_wxyz_to_xyzw(torch.from_numpy(q[3]))
        q_ref = roma.unitquat_slerp(q0, q1, torch.tensor([alpha], dtype=torch.float64))[0]
        angle = rotation_angle_deg(R, roma.unitquat_to_rotmat(q_ref))
        assert float(angle) < 1e-6


def test_batched_shapes() -> None:
    traj, t_us, _, _ = _trajectory()
    t = traj.time_s(t_us[1:3]).reshape(2, 1).expand(2, 3)
    assert traj(t).shape == (2, 3, 4, 4)


def test_gradient_with_respect_to_time_matches_finite_differences() -> None:
    traj, t_us, _, _ = _trajectory()
    t = (traj.time_s(t_us[1:5]) + 0.013).clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: traj(x)[..., :3, :], (t,), eps=1e-6, atol=1e-5)


def test_gradient_is_finite_on_a_segment_without_rotation() -> None:
    t_us = np.array([0, 100_000, 200_000])
    xyz = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    q = np.tile([1.0, 0, 0, 0], (3, 1))
    traj = Trajectory(t_us, xyz, q)
    t = torch.tensor([0.05], dtype=torch.float64, requires_grad=True)
    traj(t).sum().backward()
    assert t.grad is not None and torch.isfinite(t.grad).all()
    assert float(t.grad) == pytest.approx(10.0)


def test_times_outside_coverage_raise() -> None:
    traj, _t_us, _, _ = _trajectory()
    assert bool(traj.covers(torch.tensor(0.0, dtype=torch.float64)))
    assert not bool(traj.covers(torch.tensor(-1e-3, dtype=torch.float64)))
    with pytest.raises(TrajectoryCoverageError, match="covers"):
        traj(torch.tensor([traj.end_s + 0.01], dtype=torch.float64))
    with pytest.raises(TrajectoryCoverageError):
        traj(torch.tensor([-0.5], dtype=torch.float64))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_a_deferred_check_refuses_later_what_the_immediate_one_refuses(dtype: torch.dtype) -> None:
    """Training steps defer the check, which would read a flag back from the device at every
    call, to the epoch's end; what they let through is what the immediate check lets through."""
    t_us = 1_369_735_351_995_373 + np.arange(50) * 100_000
    xyz = np.stack([np.arange(50.0), np.zeros(50), np.zeros(50)], axis=1)
    traj = Trajectory(t_us, xyz, np.tile([1.0, 0, 0, 0], (50, 1)), dtype=dtype)
    on_ends = traj.time_s(t_us[[0, -1]]).to(dtype)  # float32's end 95 ns past float64's
    past = torch.tensor([1.0, traj.end_s + 1e-3], dtype=dtype)
    with traj.deferred_coverage():
        traj(on_ends)
        traj(on_ends[:0])  # no time asked for: nothing to record
        with traj.deferred_coverage():  # nested: the outer record keeps it
            T = traj(past)
        traj(torch.tensor([2.0], dtype=dtype))
    # Meanwhile a time past the end gets the end's pose, as within the ends' slack.
    assert float(T[1, 0, 3]) == pytest.approx(49.0)
    with pytest.raises(
        TrajectoryCoverageError, match=re.escape(f"asked for {traj.end_s + 1e-3:.6f}")
    ):
        traj.check_deferred()
    traj.check_deferred()  # refused once: the record is emptied
    with traj.deferred_coverage():
        traj(on_ends)
        traj(torch.tensor([-0.5], dtype=torch.float64))  # float64 whatever the trajectory's
    with pytest.raises(TrajectoryCoverageError, match=re.escape("asked for -0.500000")):
        traj.check_deferred()
    # Outside the block the check is immediate again.
    with pytest.raises(TrajectoryCoverageError):
        traj(past)


def test_bad_inputs() -> None:
    with pytest.raises(ValueError, match="at least 2"):
        Trajectory(np.array([0]), np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]))
    with pytest.raises(ValueError, match="strictly increasing"):
        Trajectory(np.array([0, 0]), np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)))


def test_float32_output_keeps_sub_millisecond_resolution() -> None:
    """Times are relative to the first sample, so float32 poses still resolve 0.1 ms."""
    t_us = np.array([1_700_000_000_000_000, 1_700_000_000_100_000])
    traj = Trajectory(
        t_us,
        np.array([[0.0, 0, 0], [1.0, 0, 0]]),
        np.tile([1.0, 0, 0, 0], (2, 1)),
        dtype=torch.float32,
    )
    x = traj(traj.time_s(1_700_000_000_050_100).float())[0, 3]
    assert float(x) == pytest.approx(0.501, abs=1e-5)
    assert math.isfinite(float(x))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_frames_on_the_first_and_last_sample_are_inside(dtype: torch.dtype) -> None:
    """Poses given per camera frame put the first and last frame on the trajectory's ends."""
    t_us = 1_369_735_351_995_373 + np.arange(50) * 100_000  # KITTI-360's 10 Hz, 4.9 s
    xyz = np.stack([np.arange(50.0), np.zeros(50), np.zeros(50)], axis=1)
    q = np.tile([1.0, 0, 0, 0], (50, 1))
    traj = Trajectory(t_us, xyz, q, dtype=dtype)
    t = traj.time_s(t_us).to(dtype)  # float32 4.9 lies 95 ns past float64 4.9
    assert bool(traj.covers(t).all())
    R, pos = traj.rotation_translation(t)
    assert pos[:, 0].double().numpy() == pytest.approx(xyz[:, 0], abs=1e-4)
    assert torch.allclose(R, torch.eye(3, dtype=dtype).expand_as(R))
    # A step past an end is still outside: the slack is the arithmetic's, not a margin.
    with pytest.raises(TrajectoryCoverageError):
        traj(torch.tensor([traj.end_s + 1e-3], dtype=dtype))


def test_extrapolation_continues_the_edge_segments_motion() -> None:
    t_us = np.array([0, 100_000, 200_000])
    xyz = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    yaw = np.array([0.0, 0.1, 0.2])
    q = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], axis=1)
    traj = Trajectory(t_us, xyz, q)
    R, pos = traj.rotation_translation(torch.tensor([-0.05, 0.25], dtype=torch.float64),
                                       extrapolate=True)  # fmt: skip
    assert pos[:, 0].tolist() == pytest.approx([-0.5, 2.5])
    angles = torch.atan2(R[:, 1, 0], R[:, 0, 0])
    assert angles.tolist() == pytest.approx([-0.05, 0.25])
