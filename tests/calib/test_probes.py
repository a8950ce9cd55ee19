from __future__ import annotations

import math
from collections.abc import Callable

import torch

from soac.calib.params import CalibrationModel
from soac.calib.probes import (
    STEP_HALVINGS,
    Probe,
    delta_to,
    evaluate,
    optimum_step,
    perturbed_poses,
    spread_of,
)
from soac.geometry.trajectory import Trajectory
from soac.log import DriveLog
from soac.log.poses import pose_to_matrix


def linear_probe(
    A: torch.Tensor, x_true: torch.Tensor, x_hat: torch.Tensor, gen: torch.Generator
) -> Probe:
    """Residuals ``A (x_hat + Δ) - b`` with noise shared within clusters of 20 rows."""
    n = A.shape[0]
    clusters = torch.arange(n) // 20
    shared = torch.randn(int(clusters.max()) + 1, generator=gen, dtype=torch.float64)[clusters]
    b = A @ x_true + 0.05 * shared + 0.01 * torch.randn(n, generator=gen, dtype=torch.float64)

    def residual(delta: torch.Tensor) -> torch.Tensor:
        return A @ (x_hat + delta) - b

    return Probe("linear", "photometric", residual, clusters, n)


def test_gauss_newton_step_and_sandwich_covariance_match_a_linear_problem() -> None:
    gen = torch.Generator().manual_seed(0)
    # Rows of one cluster look alike, as neighbouring pixels of a patch do.
    per_cluster = torch.randn(30, 7, generator=gen, dtype=torch.float64)
    A = per_cluster.repeat_interleave(20, 0) + 0.2 * torch.randn(
        600, 7, generator=gen, dtype=torch.float64
    )
    x_true = torch.zeros(7, dtype=torch.float64)
    x_hat = torch.full((7,), 0.01, dtype=torch.float64)
    estimates, covs = [], []
    for _ in range(300):
        probe = linear_probe(A, x_true, x_hat, gen)
        ev = evaluate([probe], torch.zeros(7, dtype=torch.float64), learn_time=True)
        assert ev.step is not None and ev.covariance is not None
        # Linear: the step lands exactly on the least-squares optimum.
        estimates.append(x_hat + ev.step.double())
        covs.append(ev.covariance)
    est = torch.stack(estimates)
    empirical = est.var(0)
    predicted = torch.stack(covs).mean(0).diagonal()
    ratio = predicted / empirical
    assert bool(((ratio > 0.7) & (ratio < 1.4)).all()), ratio
    # Treating every row as independent would claim far more certainty than there is.
    naive = (0.05**2 + 0.01**2) * torch.linalg.inv(A.T @ A).diagonal()
    assert bool((predicted > 5 * naive).all())


def test_before_after_overlap_and_units() -> None:
    gen = torch.Generator().manual_seed(1)
    A = torch.randn(200, 7, generator=gen, dtype=torch.float64)
    probe = linear_probe(
        A, torch.zeros(7, dtype=torch.float64), torch.zeros(7, dtype=torch.float64), gen
    )
    back = torch.full((7,), 0.5, dtype=torch.float64)
    ev = evaluate([probe], back, learn_time=False)
    assert ev.before > 5 * ev.after
    assert ev.samples == 200 and math.isclose(ev.overlap_fraction, 200 / 3 / 200)
    assert ev.covariance is not None and ev.covariance.shape == (6, 6)
    s = spread_of(ev.covariance, False, covariance=True)
    assert s["time_ms"] is None and s["rotation_deg"] is not None
    step = spread_of(
        torch.tensor([0.0, 0.0, math.radians(2.0), 0.03, 0.04, 0.0, 0.005], dtype=torch.float64),
        True,
        covariance=False,
    )
    assert math.isclose(step["rotation_deg"], 2.0) and math.isclose(step["translation_cm"], 5.0)
    assert math.isclose(step["time_ms"], 5.0)


def test_support_probes_tighten_the_covariance_but_are_not_the_residual() -> None:
    gen = torch.Generator().manual_seed(2)
    zero = torch.zeros(7, dtype=torch.float64)
    # The main probe hardly sees the last three parameters; the support probe does.
    A = torch.randn(400, 7, generator=gen, dtype=torch.float64)
    A[:, 4:] *= 0.01
    B = torch.zeros(400, 7, dtype=torch.float64)
    B[:, 4:] = torch.randn(400, 3, generator=gen, dtype=torch.float64)
    main = linear_probe(A, zero, zero, gen)
    alone = evaluate([main], torch.full((7,), 0.1, dtype=torch.float64), learn_time=True)
    support = linear_probe(B, zero, zero, gen)
    both = evaluate(
        [main], torch.full((7,), 0.1, dtype=torch.float64), learn_time=True, support=[support]
    )
    assert both.before == alone.before and both.after == alone.after
    assert both.samples == alone.samples and both.overlap_fraction == alone.overlap_fraction
    assert alone.covariance is not None and both.covariance is not None
    tight = both.covariance.diagonal()[4:] / alone.covariance.diagonal()[4:]
    assert bool((tight < 0.01).all())
    # Weighted down to nothing, the support probe no longer constrains them.
    support.weight = 1e-12
    faint = evaluate([main], zero, learn_time=True, support=[support])
    assert faint.covariance is not None
    assert bool((faint.covariance.diagonal()[4:] > 0.5 * alone.covariance.diagonal()[4:]).all())


def test_without_the_step_the_evidence_is_the_same_and_no_step_is_searched() -> None:
    calls = 0

    def counted_probe() -> Probe:
        gen = torch.Generator().manual_seed(3)
        A = torch.randn(200, 7, generator=gen, dtype=torch.float64)
        x_hat = torch.full((7,), 0.02, dtype=torch.float64)
        probe = linear_probe(A, torch.zeros(7, dtype=torch.float64), x_hat, gen)
        residual = probe.residual

        def counted(delta: torch.Tensor) -> torch.Tensor:
            nonlocal calls
            calls += 1
            return residual(delta)

        probe.residual = counted
        return probe

    back = torch.full((7,), 0.5, dtype=torch.float64)
    full = evaluate([counted_probe()], back, learn_time=True)
    with_step, calls = calls, 0
    bare = evaluate([counted_probe()], back, learn_time=True, with_step=False)
    assert full.step is not None and bare.step is None
    assert (bare.before, bare.after, bare.samples) == (full.before, full.after, full.samples)
    assert full.covariance is not None and bare.covariance is not None
    assert torch.equal(bare.covariance, full.covariance)
    # The line search's trial lengths are the only evaluations left out.
    assert with_step - calls == STEP_HALVINGS + 1, (with_step, calls)


def test_no_probe_data_means_no_evidence() -> None:
    empty = Probe(
        "x",
        "depth",
        lambda d: torch.zeros(0, dtype=torch.float64),
        torch.zeros(0, dtype=torch.long),
        100,
    )
    ev = evaluate([empty], torch.zeros(7, dtype=torch.float64), learn_time=True)
    assert ev.covariance is None and ev.samples == 0 and ev.overlap_fraction == 0.0


def test_delta_to_the_prior_reproduces_the_prior_poses(curve_log: DriveLog) -> None:
    s = curve_log.trajectory_samples
    traj = Trajectory(s.t_us, s.translations, s.quats_wxyz, dtype=torch.float64)
    priors = curve_log.priors()
    truth = curve_log.ground_truth()
    assert truth is not None
    # Start the model at ground truth, then ask for the Δ that leads to the prior.
    model = CalibrationModel(truth, curve_log.reference, traj, 2.0, 0.5)
    sid = "cam_front_left"
    t = traj.time_s([f.t_us for f in curve_log.frames[sid]])
    delta = delta_to(model, sid, priors[sid])
    got = perturbed_poses(model, sid, t, delta)
    want = traj(t + priors[sid].time_offset_s) @ pose_to_matrix(priors[sid])
    assert torch.allclose(got, want, atol=1e-9)


def saturating(
    seed: int, x: float
) -> tuple[Callable[[torch.Tensor], float], torch.Tensor, torch.Tensor]:
    """A saturating residual ``atan(3 A (x + Δ))``, far from whose zero the linear model's
    step lands past it: its loss, the reported step and the full Gauss-Newton step."""
    gen = torch.Generator().manual_seed(seed)
    A = torch.randn(300, 7, generator=gen, dtype=torch.float64)
    x_hat = torch.full((7,), x, dtype=torch.float64)

    def residual(delta: torch.Tensor) -> torch.Tensor:
        return torch.atan(3.0 * (A @ (x_hat + delta)))

    probe = Probe("saturating", "photometric", residual, torch.arange(300) // 10, 300)
    ev = evaluate([probe], torch.zeros(7, dtype=torch.float64), learn_time=True)
    assert ev.step is not None
    r0 = residual(torch.zeros(7, dtype=torch.float64))
    J = 3.0 * A / (1 + (3.0 * (A @ x_hat)) ** 2)[:, None]
    full = -torch.linalg.solve(J.T @ J, J.T @ r0)
    return (lambda delta: float(residual(delta).pow(2).sum())), ev.step, full


def test_a_step_that_overshoots_is_shortened_until_the_probe_confirms_it() -> None:
    loss, step, full = saturating(3, 0.6)
    zero = loss(torch.zeros(7, dtype=torch.float64))
    assert loss(step) < zero
    # The full Gauss-Newton step from here raises the loss, so what is reported is shorter.
    assert loss(full) > zero
    assert 0 < float(step.norm()) < float(full.norm())


def test_the_reported_step_is_the_length_with_the_lowest_probe_loss() -> None:
    loss, step, full = saturating(6, 0.1)
    # The full step lowers the loss, but lands about as far past the minimum along its
    # line as the estimate sits before it: the distance to the optimum is half of it.
    assert loss(full) < loss(torch.zeros(7, dtype=torch.float64))
    assert loss(full / 2) < loss(full) / 2
    assert torch.allclose(step, full / 2, rtol=1e-3, atol=1e-6)


def test_no_step_is_reported_where_the_estimate_is_already_the_probe_optimum() -> None:
    gen = torch.Generator().manual_seed(4)
    A = torch.randn(300, 7, generator=gen, dtype=torch.float64)

    # Every residual grows whichever way the estimate moves, three times as fast one way:
    # the differenced Jacobian is -A and the linear model asks for a step, but any step
    # raises the loss.
    def residual(delta: torch.Tensor) -> torch.Tensor:
        x = A @ delta
        return 0.1 + torch.relu(x) + 3.0 * torch.relu(-x)

    probe = Probe("kinked", "photometric", residual, torch.arange(300) // 10, 300)
    ev = evaluate([probe], torch.zeros(7, dtype=torch.float64), learn_time=True)
    assert ev.step is not None and float(ev.step.abs().max()) == 0.0
    assert ev.covariance is not None  # the covariance is still the linear model's


def test_a_step_past_the_trajectory_is_shortened_to_one_that_has_poses() -> None:
    from soac.geometry.trajectory import TrajectoryCoverageError

    gen = torch.Generator().manual_seed(5)
    A = torch.randn(300, 7, generator=gen, dtype=torch.float64)
    x_hat = torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 3.0], dtype=torch.float64)

    def residual(delta: torch.Tensor) -> torch.Tensor:
        if abs(float(delta[6])) > 0.5:
            raise TrajectoryCoverageError("asked for a time the trajectory does not cover")
        return A @ (x_hat + delta)

    probe = Probe("timed", "photometric", residual, torch.arange(300) // 10, 300)
    ev = evaluate([probe], torch.zeros(7, dtype=torch.float64), learn_time=True)
    assert ev.step is not None
    # The full step is -x_hat (a linear problem); halved three times it fits.
    assert torch.allclose(ev.step, -x_hat / 8, atol=1e-6)


def test_the_optimum_of_probes_summed_is_their_joint_least_squares_optimum() -> None:
    gen = torch.Generator().manual_seed(7)
    A = torch.randn(400, 7, generator=gen, dtype=torch.float64)
    x_hat = torch.zeros(7, dtype=torch.float64)
    # Two NeRFs that prefer different poses, as two draws of the reference NeRF do.
    a = linear_probe(A, torch.full((7,), 0.02, dtype=torch.float64), x_hat, gen)
    b = linear_probe(A, torch.full((7,), -0.01, dtype=torch.float64), x_hat, gen)
    zero = torch.zeros(7, dtype=torch.float64)
    alone = evaluate([a], zero, learn_time=True).step
    assert alone is not None
    step_a = optimum_step([a], learn_time=True)
    assert step_a is not None and torch.allclose(step_a, alone)
    both = optimum_step([a, b], learn_time=True)
    step_b = optimum_step([b], learn_time=True)
    assert both is not None and step_b is not None
    # The same design: the joint optimum is the mean of each one's.
    assert torch.allclose(both, (step_a + step_b) / 2, atol=1e-9)
    assert float(both.norm()) < float(step_a.norm())
    # Six parameters where the time offset is not estimated; nothing without data.
    six = optimum_step([a], learn_time=False)
    assert six is not None and six.shape == (6,)
    empty = Probe("none", "photometric", a.residual, torch.zeros(0, dtype=torch.long), 0)
    assert optimum_step([empty], learn_time=True) is None
