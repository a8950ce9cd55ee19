"""Ground-truth-free evidence for one sensor's estimate, from the trained NeRFs.

A *probe* is a fixed set of the sensor's observations (camera patches or LiDAR rays) rendered
through another sensor's NeRF, as a residual vector ``r(Δ)`` of a small physical change
``Δ = (rotation vector rad, translation m, time s)`` applied on top of the estimate. From it:

- residuals at the estimate and at the prior (``Δ`` that leads back to the prior);
- the Jacobian ``J = ∂r/∂Δ`` by central differences (renders are deterministic off-train);
- a cluster-robust ("sandwich") covariance ``H⁻¹ (Σ_c g_c g_cᵀ) H⁻¹`` with ``H = JᵀJ`` and
  ``g_c = J_cᵀ r_c`` per patch or LiDAR scan: neighbouring pixels share their errors, so
  treating each pixel as independent would claim far too much certainty;
- the Gauss-Newton step ``-H⁻¹ Jᵀ r``, at the length (full, halved, ...) with the lowest probe
  loss: how far the estimate sits from the probe's optimum.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from soac.calib.dataset import (
    CameraData,
    LidarBatch,
    LidarData,
    PatchBatch,
    camera_rays,
    lidar_rays,
)
from soac.calib.params import CalibrationModel
from soac.calib.scan_match import (
    ScanTargets,
    associate,
    cauchy,
    in_partner_frame,
    matched_distances,
    point_to_plane,
)
from soac.calib.visibility import VisibilityGrid
from soac.geometry.se3 import make_transform, rotmat_to_rotvec, rotvec_to_rotmat
from soac.geometry.trajectory import TrajectoryCoverageError
from soac.log.poses import pose_to_matrix
from soac.log.schema import SensorPose
from soac.nerf import losses
from soac.nerf.renderer import RenderOutput, VolumeRenderer, surface_width
from soac.nerf.scenebox import SceneBox

CHUNK_RAYS = 16384
FD_STEPS = (1e-3, 1e-3, 1e-3, 0.01, 0.01, 0.01, 2e-3)
"""Central-difference steps: 0.057° per rotation axis, 1 cm per translation axis, 2 ms."""
MIN_PROBE_ENTRIES = 32
STEP_HALVINGS = 4


@dataclass
class Target:
    """A NeRF a sensor is checked against; ``grid`` limits it to the space it was trained on."""

    name: str
    renderer: VolumeRenderer
    grid: VisibilityGrid | None


@dataclass
class Probe:
    target: str
    kind: str
    """``photometric``, ``depth``, ``surface`` or ``scan`` (LiDAR scan consistency)."""
    residual: Callable[[torch.Tensor], torch.Tensor]
    """``Δ (7,)`` to ``(M,)`` residuals."""
    clusters: torch.Tensor
    """``(M,)`` cluster of each residual (patch or scan)."""
    rays: int
    """Probe rays, before the filter to trained space."""
    at_estimate: torch.Tensor | None = None
    """``residual(0)`` where building the probe already rendered it."""
    weight: float = 1.0
    """Weight of its squared residuals in the covariance and step, as its term weighs in
    the registration's loss."""

    def at_zero(self) -> torch.Tensor:
        if self.at_estimate is None:
            zero = torch.zeros(7, dtype=torch.float64, device=self.clusters.device)
            self.at_estimate = self.residual(zero)
        return self.at_estimate


@dataclass
class Evidence:
    before: float
    after: float
    samples: int
    overlap_fraction: float
    covariance: torch.Tensor | None
    """``(P, P)`` in rad / m / s units, ``P`` = 7 or 6 (no time); ``None`` without data."""
    step: torch.Tensor | None
    """``(P,)`` Gauss-Newton step to the probe optimum, at the length the probe's loss prefers."""


def perturbed_poses(
    calib: CalibrationModel, sid: str, t_rel: torch.Tensor, delta: torch.Tensor
) -> torch.Tensor:
    """``T_world_s`` ``(N, 4, 4)`` with ``delta`` applied on top of the current estimate."""
    with torch.no_grad():
        T = calib.extrinsic(sid)
        dt = calib.time_offset(sid)
        delta = delta.to(T.dtype)
        R = rotvec_to_rotmat(delta[:3]) @ T[:3, :3]
        t = T[:3, 3] + delta[3:6]
        return calib.trajectory(t_rel + dt + delta[6]) @ make_transform(R, t)


def delta_to(calib: CalibrationModel, sid: str, pose: SensorPose) -> torch.Tensor:
    """The ``Δ`` that takes the current estimate of ``sid`` to ``pose``."""
    with torch.no_grad():
        T = calib.extrinsic(sid).double().cpu()
        P = pose_to_matrix(pose)
        rot = rotmat_to_rotvec(P[:3, :3] @ T[:3, :3].T)
        d_t = P[:3, 3] - T[:3, 3]
        d_time = pose.time_offset_s - float(calib.time_offset(sid))
        return torch.cat([rot, d_t, torch.tensor([d_time], dtype=torch.float64)])


def _render(
    renderer: VolumeRenderer,
    o: torch.Tensor,
    d: torch.Tensor,
    guide: torch.Tensor | None = None,
    seen: Callable[[torch.Tensor], torch.Tensor] | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """rgb, depth, and the fine samples' points, weights and distances, in chunks; no
    gradients."""
    outs: list[RenderOutput] = []
    with torch.no_grad():
        for k in range(0, o.shape[0], CHUNK_RAYS):
            sl = slice(k, k + CHUNK_RAYS)
            outs.append(
                renderer(
                    o[sl],
                    d[sl],
                    train=False,
                    interlevel=False,
                    guide_m=None if guide is None else guide[sl],
                    seen=seen,
                )
            )
    return (
        torch.cat([x.rgb for x in outs]),
        torch.cat([x.depth for x in outs]),
        torch.cat([x.points for x in outs]),
        torch.cat([x.weights for x in outs]),
        torch.cat([x.distances for x in outs]),
    )


def camera_probe(
    calib: CalibrationModel,
    cam: CameraData,
    target: Target,
    patches: PatchBatch,
    min_seen: float,
) -> Probe:
    """Photometric residuals of ``cam``'s ``patches`` rendered by ``target``."""
    zero = torch.zeros(7, dtype=torch.float64, device=cam.images.device)
    o, d = camera_rays(perturbed_poses(calib, cam.id, cam.t_rel, zero), cam, patches)
    rgb0, _, pts, w, _ = _render(target.renderer, o, d)
    keep = patches.valid.reshape(-1).clone()
    if target.grid is not None:
        keep &= target.grid.weight_fraction(pts, w) >= min_seen
    b, p = patches.v.shape[:2]
    cluster = torch.arange(b, device=keep.device).repeat_interleave(p * p)[keep]
    want = patches.rgb.reshape(-1, 3)[keep]

    def residual(delta: torch.Tensor) -> torch.Tensor:
        o, d = camera_rays(perturbed_poses(calib, cam.id, cam.t_rel, delta), cam, patches)
        rgb, *_ = _render(target.renderer, o[keep], d[keep])
        return (rgb - want).reshape(-1).double()

    # The filter's render is the estimate's: each ray renders alone, so its rows are residual(0).
    at_estimate = (rgb0[keep] - want).reshape(-1).double()
    return Probe(
        target.name, "photometric", residual, cluster.repeat_interleave(3), b * p * p, at_estimate
    )


def lidar_probe(
    calib: CalibrationModel,
    lidar: LidarData,
    target: Target,
    batch: LidarBatch,
    box: SceneBox,
    kind: str = "depth",
    seen_only: bool = False,
) -> Probe:
    """Residuals of ``lidar``'s rays rendered by ``target``, as the LiDAR was registered:
    ``depth``, the range residual (m); ``surface``, per ray the square root of
    :func:`soac.nerf.losses.surface_miss`, so that their sum of squares is the loss.
    ``seen_only`` renders density only in the target's seen space."""
    if kind not in ("depth", "surface"):
        raise ValueError(f"lidar_probe: kind must be 'depth' or 'surface', got {kind!r}")
    zero = torch.zeros(7, dtype=torch.float64, device=lidar.points.device)
    _, _, rng, end = lidar_rays(perturbed_poses(calib, lidar.id, lidar.t_rel, zero), batch)
    keep = torch.ones_like(rng, dtype=torch.bool)
    grid = target.grid
    if grid is not None:
        keep = grid.query(box.contract(end))
    seen = grid.query if seen_only and grid is not None else None

    def residual(delta: torch.Tensor) -> torch.Tensor:
        poses = perturbed_poses(calib, lidar.id, lidar.t_rel, delta)
        o, d, r, _ = lidar_rays(poses, batch)
        r = r[keep]
        _, depth, _, w, dist = _render(target.renderer, o[keep], d[keep], guide=r, seen=seen)
        if kind == "depth":
            return (depth - r).double()
        hit = losses.surface_hit(w, dist, r, surface_width(r))
        return (1.0 - hit).clamp_min(1e-8).sqrt().double()

    return Probe(target.name, kind, residual, batch.frame[keep], int(rng.shape[0]))


def scan_probe(
    calib: CalibrationModel,
    lidar: LidarData,
    targets: ScanTargets,
    batch: LidarBatch,
    partner: torch.Tensor,
    gate_m: float,
    scale_m: float,
) -> Probe:
    """The LiDAR's scan-to-scan consistency as residuals (signed square roots of the Cauchy
    loss, so that their sum of squares is the loss), matched once at the estimate; the
    clusters are the source scans."""
    zero = torch.zeros(7, dtype=torch.float64, device=lidar.points.device)
    q0 = in_partner_frame(perturbed_poses(calib, lidar.id, lidar.t_rel, zero), batch, partner)
    keep, best = associate(q0, batch, partner, targets, gate_m)

    def residual(delta: torch.Tensor) -> torch.Tensor:
        q = in_partner_frame(perturbed_poses(calib, lidar.id, lidar.t_rel, delta), batch, partner)
        r = point_to_plane(q, partner, keep, best, targets).double()
        return torch.sign(r) * cauchy(r, scale_m).sqrt()

    return Probe("scans", "scan", residual, batch.frame[keep], int(batch.frame.shape[0]))


def scan_fit(
    calib: CalibrationModel,
    lidar: LidarData,
    targets: ScanTargets,
    batch: LidarBatch,
    partner: torch.Tensor,
    delta: torch.Tensor,
    gate_m: float,
    scale_m: float,
) -> float:
    """Mean Cauchy loss of the scan consistency with ``delta`` on the estimate, matched
    afresh there; a point with no target within the gate counts as one at the gate, so
    that a prior that scatters the scans does not look better for matching fewer points."""
    poses = perturbed_poses(calib, lidar.id, lidar.t_rel, delta)
    r, keep = matched_distances(poses, batch, partner, targets, gate_m)
    cap = float(cauchy(torch.tensor(gate_m), scale_m))
    loss = torch.full(keep.shape, cap, dtype=torch.float64, device=keep.device)
    loss[keep] = cauchy(r.double(), scale_m)
    return float(loss.mean())


def evaluate(
    probes: list[Probe],
    back_to_prior: torch.Tensor,
    learn_time: bool,
    support: list[Probe] | None = None,
    with_step: bool = True,
) -> Evidence:
    """Residuals before/after, sandwich covariance and Gauss-Newton step over ``probes``;
    ``support`` probes (other kinds of evidence the estimate was fitted to) join the
    covariance and the step, not the residuals, the overlap or the evidence's existence.
    ``with_step=False`` leaves the step out (``None``) and saves its line search's renders,
    for a caller that has the step to the optimum from elsewhere."""
    probes = [p for p in probes if p.clusters.numel() >= MIN_PROBE_ENTRIES]
    rays = sum(p.rays for p in probes) or 1
    if not probes:
        return Evidence(math.nan, math.nan, 0, 0.0, None, None)
    dev = probes[0].clusters.device
    r = torch.cat([p.at_zero() for p in probes])
    r_prior = torch.cat([p.residual(back_to_prior.to(dev)) for p in probes])
    kind = probes[0].kind
    if kind == "photometric":
        after, before = float(r.pow(2).mean().sqrt()), float(r_prior.pow(2).mean().sqrt())
        entries_per_ray = 3
    elif kind == "surface":
        # The loss itself: the mean share of ray weight that missed the measured surface.
        after, before = float(r.pow(2).mean()), float(r_prior.pow(2).mean())
        entries_per_ray = 1
    else:
        after, before = float(r.abs().mean()), float(r_prior.abs().mean())
        entries_per_ray = 1
    samples = int(r.numel())
    overlap = min(1.0, samples / entries_per_ray / rays)
    n_params = 7 if learn_time else 6
    fitted = probes + [p for p in support or [] if p.clusters.numel() >= MIN_PROBE_ENTRIES]
    lin = _linearise(fitted, n_params)
    # Scores at the probe's optimum: at the estimate they would also carry the offset to
    # it, which the step already reports.
    r_opt = lin.r + lin.J @ lin.step
    step = _best_length(fitted, lin.sqrt_w, lin.r, lin.step) if with_step else None
    scores = torch.zeros(lin.clusters, n_params, dtype=torch.float64, device=dev)
    scores.index_add_(0, lin.cluster, lin.J * r_opt[:, None])
    # Few clusters (LiDAR scans) for seven parameters: the textbook G/(G-1) leaves the
    # sandwich biased low, G/(G-P) does not.
    meat = scores.T @ scores * (lin.clusters / max(lin.clusters - n_params, 1))
    cov = lin.H_inv @ meat @ lin.H_inv
    return Evidence(
        before, after, samples, overlap, cov.cpu(), None if step is None else step.cpu()
    )


def optimum_step(probes: list[Probe], learn_time: bool) -> torch.Tensor | None:
    """``(P,)`` the Gauss-Newton step from the estimate to the optimum of ``probes``' summed
    squared residuals (weighted as :func:`evaluate` weighs them), at the length the probes'
    loss prefers; ``None`` without data. :func:`evaluate`'s step, without the residuals at
    the prior or the covariance."""
    fitted = [p for p in probes if p.clusters.numel() >= MIN_PROBE_ENTRIES]
    if not fitted:
        return None
    lin = _linearise(fitted, 7 if learn_time else 6)
    return _best_length(fitted, lin.sqrt_w, lin.r, lin.step).cpu()


@dataclass
class _Linearised:
    """The weighted least-squares problem of some probes, linearised at the estimate."""

    sqrt_w: torch.Tensor
    """``(M,)`` square roots of the residuals' weights."""
    r: torch.Tensor
    """``(M,)`` weighted residuals at the estimate."""
    J: torch.Tensor
    """``(M, P)`` their Jacobian, by central differences."""
    H_inv: torch.Tensor
    """``(P, P)`` inverse of ``JᵀJ`` (ridged)."""
    step: torch.Tensor
    """``(P,)`` the full Gauss-Newton step ``-H⁻¹ Jᵀ r``."""
    cluster: torch.Tensor
    """``(M,)`` each residual's cluster, numbered apart across probes."""
    clusters: int


def _linearise(fitted: list[Probe], n_params: int) -> _Linearised:
    dev = fitted[0].clusters.device
    sqrt_w = torch.cat(
        [
            torch.full((p.clusters.numel(),), math.sqrt(p.weight), dtype=torch.float64)
            for p in fitted
        ]
    ).to(dev)
    r_fit = torch.cat([p.at_zero() for p in fitted]) * sqrt_w
    cols = []
    for k in range(n_params):
        e = torch.zeros(7, dtype=torch.float64, device=dev)
        e[k] = FD_STEPS[k]
        plus = torch.cat([p.residual(e) for p in fitted])
        minus = torch.cat([p.residual(-e) for p in fitted])
        cols.append((plus - minus) / (2 * FD_STEPS[k]) * sqrt_w)
    J = torch.stack(cols, dim=1)
    # Clusters are numbered per probe; offset them so that no two probes share one.
    ids, base = [], 0
    for p in fitted:
        u, inv = torch.unique(p.clusters, return_inverse=True)
        ids.append(inv + base)
        base += u.numel()
    H = J.T @ J
    ridge = 1e-12 * float(torch.diagonal(H).max().clamp_min(1e-30))
    H_inv = torch.linalg.inv(H + ridge * torch.eye(n_params, dtype=H.dtype, device=dev))
    step = -H_inv @ (J.T @ r_fit)
    return _Linearised(sqrt_w, r_fit, J, H_inv, step, torch.cat(ids), base)


def _best_length(
    fitted: list[Probe], sqrt_w: torch.Tensor, r_fit: torch.Tensor, step: torch.Tensor
) -> torch.Tensor:
    """The length of the Gauss-Newton ``step`` ``(P,)`` (1, 1/2, ... 1/2^STEP_HALVINGS) with
    the lowest weighted probe loss; zero if none lowers it.

    The step is reported as how far the estimate sits from the probe's optimum. On a loss
    far from quadratic the full step can overshoot the probe's minimum, and merely lowering
    the loss is no sign of the minimum either (on a quadratic every length up to twice the
    optimum's does), so the length of lowest loss is taken."""
    best_loss = float(r_fit.pow(2).sum())
    best = torch.zeros_like(step)
    delta = torch.zeros(7, dtype=torch.float64, device=step.device)
    for k in range(STEP_HALVINGS + 1):
        trial = step * 0.5**k
        delta[: step.numel()] = trial
        try:
            r = torch.cat([p.residual(delta) for p in fitted]) * sqrt_w
        except TrajectoryCoverageError:
            continue  # a time step past the trajectory's ends: no pose to check it at
        loss = float(r.pow(2).sum())
        if loss < best_loss:
            best_loss, best = loss, trial
    return best


def spread_of(
    cov_or_step: torch.Tensor | None, learn_time: bool, *, covariance: bool
) -> dict[str, float | None]:
    """Rotation deg / translation cm / time ms sizes of a covariance or a step vector."""
    if cov_or_step is None:
        return {"rotation_deg": None, "translation_cm": None, "time_ms": None}
    if covariance:
        c = cov_or_step
        rot = math.sqrt(max(float(torch.diagonal(c)[:3].sum()), 0.0))
        tr = math.sqrt(max(float(torch.diagonal(c)[3:6].sum()), 0.0))
        tm = math.sqrt(max(float(c[6, 6]), 0.0)) if learn_time else None
    else:
        s = cov_or_step
        rot, tr = float(s[:3].norm()), float(s[3:6].norm())
        tm = abs(float(s[6])) if learn_time else None
    return {
        "rotation_deg": math.degrees(rot),
        "translation_cm": 100 * tr,
        "time_ms": None if tm is None else 1e3 * tm,
    }
