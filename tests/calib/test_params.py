from __future__ import annotations

import torch

from soac.calib.params import CalibrationModel
from soac.calibration import pose_difference
from soac.log import DriveLog


def _model(log: DriveLog, **kwargs: object) -> CalibrationModel:
    from soac.geometry.trajectory import Trajectory

    s = log.trajectory_samples
    traj = Trajectory(s.t_us, s.translations, s.quats_wxyz, dtype=torch.float32)
    return CalibrationModel(log.priors(), log.reference, traj, 2.0, 0.5, **kwargs)  # type: ignore[arg-type]


def test_starts_at_the_prior(small_log: DriveLog) -> None:
    est = _model(small_log).estimate()
    for sid, prior in small_log.priors().items():
        rot, trans, dt = pose_difference(est[sid], prior)
        assert rot < 1e-3 and trans < 1e-6 and dt < 1e-7


def test_corrections_are_bounded(small_log: DriveLog) -> None:
    m = _model(small_log)
    with torch.no_grad():
        for c in m.corrections.values():
            c.u_translation.fill_(1e4)
            c.v_time.fill_(-1e4)
    est = m.estimate()
    for sid, prior in small_log.priors().items():
        if sid == small_log.reference:
            assert est[sid].is_identity()
            continue
        moved = [a - b for a, b in zip(est[sid].translation, prior.translation, strict=True)]
        assert max(abs(v) for v in moved) <= 2.0 + 1e-5
        assert abs(est[sid].time_offset_s - prior.time_offset_s) <= 0.5 + 1e-6


def test_reference_has_no_parameters(small_log: DriveLog) -> None:
    m = _model(small_log)
    assert small_log.reference not in m.corrections
    assert len(m.calibration_parameters()) == 3 * (len(small_log.priors()) - 1)


def test_pose_gradients_reach_every_parameter(small_log: DriveLog) -> None:
    m = _model(small_log)
    sid = "lidar_top"
    t = torch.tensor([0.5, 1.0])
    m.poses(sid, t).sum().backward()
    c = m.corrections[sid]
    for p in (c.rotvec, c.u_translation, c.v_time):
        assert p.grad is not None and p.grad.abs().sum() > 0


def test_time_can_be_frozen(small_log: DriveLog) -> None:
    from soac.geometry.trajectory import Trajectory

    s = small_log.trajectory_samples
    traj = Trajectory(s.t_us, s.translations, s.quats_wxyz, dtype=torch.float32)
    m = CalibrationModel(small_log.priors(), small_log.reference, traj, 2.0, 0.5, learn_time=False)
    assert len(m.calibration_parameters()) == 2 * (len(small_log.priors()) - 1)


def test_parameter_groups_split_by_kind_and_skip_frozen_time(small_log: DriveLog) -> None:
    movable = len(small_log.priors()) - 1
    m = _model(small_log, fixed_time=frozenset({"lidar_top"}))
    groups = m.parameter_groups()
    assert {k: len(v) for k, v in groups.items()} == {
        "rotation": movable,
        "translation": movable,
        "time": movable - 1,
    }
    frozen = m.corrections["lidar_top"].v_time
    assert all(p is not frozen for p in groups["time"])


def test_a_translation_can_be_set_within_its_bound(small_log: DriveLog) -> None:
    m = _model(small_log)
    sid = "cam_front_left"
    t0 = m.extrinsic(sid)[:3, 3].detach().clone()
    target = t0 + torch.tensor([0.7, -0.3, 1.2])
    m.set_translation(sid, target)
    assert torch.allclose(m.extrinsic(sid)[:3, 3].detach(), target, atol=1e-5)
    # Beyond the 2 m bound it stops at 98% of it, where the sigmoid still has a slope.
    m.set_translation(sid, t0 + torch.tensor([5.0, 0.0, -5.0]))
    moved = m.extrinsic(sid)[:3, 3].detach() - t0
    assert torch.allclose(moved, torch.tensor([1.96, 0.0, -1.96]), atol=1e-4)
