"""A LiDAR's height searched against the final NeRFs, where its own scans cannot see it.

On a drive in a plane the scan-to-scan consistency (:mod:`soac.calib.scan_match`) does not
constrain a LiDAR's translation along the axis the vehicle turns about (hand-eye
calibration's unobservable direction): its height. Only the NeRF surfaces do, and their basin
is narrow, with shallow second minima that descending the summed loss does not leave. So the
polish searches that axis alone, by the NeRF terms alone: every :data:`COARSE_STEP_M` over the
span, then every :data:`FINE_STEP_M` around the best.

Where the registration against the frozen fields draws the reference NeRF more than once
(:mod:`soac.calib.reference_draws`), the height is searched once over the loss summed over the
draws (:func:`search_height_over`) rather than averaged from each draw's own search: the draws
are not alike, and a flat draw's loss moves the sum's minimum little. The evidence is in
docs/optimizer.md ("LiDAR").
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import roma
import torch

from soac.calib.dataset import sample_lidar

if TYPE_CHECKING:
    from soac.calib.soac_method import SoacCalibrator
    from soac.calib.visibility import VisibilityGrid
    from soac.nerf.renderer import VolumeRenderer

COARSE_STEP_M = 0.05
FINE_STEP_M = 0.01
SUMMED_FINE_M = 0.10
"""The summed search looks every :data:`FINE_STEP_M` this far either side of the summed
loss's coarse minimum, so that leaving one draw out finds its minimum on the fine grid."""
MIN_TURN_DEG = 5.0
"""Below this much turning over the whole drive the turn axis is not defined; the
reference camera's y (down, for a forward camera on a level rig) stands in."""
PROBE_SEED = 15485863
"""The renderer's sample jitter is drawn afresh from this seed at every probe, so that
every offset is compared on the same samples."""


def turn_axis(cal: SoacCalibrator) -> torch.Tensor:
    """``(3,)`` unit axis, in the reference camera's frame, that the drive turns about:
    the principal direction of the frame-to-frame rotation vectors (sign-free, so left and
    right turns agree)."""
    s = cal.log.trajectory_samples
    q = torch.as_tensor(s.quats_wxyz, dtype=torch.float64)
    R = roma.unitquat_to_rotmat(roma.quat_wxyz_to_xyzw(q))  # (N, 3, 3) T_world_ref
    steps = roma.rotmat_to_rotvec(R[:-1].transpose(1, 2) @ R[1:])  # (N-1, 3) in ref frame
    if float(steps.norm(dim=1).sum()) < math.radians(MIN_TURN_DEG):
        return torch.tensor([0.0, 1.0, 0.0])
    _, vectors = torch.linalg.eigh(steps.T @ steps)
    return vectors[:, -1].float()


def _loss_along(
    cal: SoacCalibrator, lid: str, usable: list[str], gen: torch.Generator
) -> tuple[Callable[[float], float], Callable[[float], None]]:
    """The NeRF registration loss of LiDAR ``lid`` (its scans' term left out) on
    ``cfg.polish_lidar_rays`` rays drawn from ``gen``, as a function of its offset along
    :func:`turn_axis` from where it is now, and the setter of that offset."""
    axis = turn_axis(cal).to(cal.device)
    batch = sample_lidar(cal.lidars[lid], cal.cfg.polish_lidar_rays, gen)
    start = cal.calib.extrinsic(lid)[:3, 3].detach().clone()

    def move(offset: float) -> None:
        cal.calib.set_translation(lid, start + offset * axis)

    def loss_at(offset: float) -> float:
        move(offset)
        torch.manual_seed(PROBE_SEED)
        with torch.no_grad():
            reg = cal.lidar_registration(lid, batch, usable, gen, with_scans=False)
        # No ray ended in seen space: no evidence at this offset (a zero loss is none).
        return float("inf") if reg is None or int(reg.rays) == 0 else float(reg.loss)

    return loss_at, move


def search_height(cal: SoacCalibrator, lid: str, usable: list[str], gen: torch.Generator) -> float:
    """Move LiDAR ``lid`` along :func:`turn_axis` to where its NeRF registration loss
    (its scans' term left out) on ``cfg.polish_lidar_rays`` fixed rays is lowest, within
    ``cfg.polish_lidar_height_m`` of where it is; returns the move (metres). The fields
    must be frozen, and the torch generators are left as the probes drew them (the polish
    restores them)."""
    loss_at, move = _loss_along(cal, lid, usable, gen)
    best = grid_minimum(loss_at, cal.cfg.polish_lidar_height_m)
    move(best)
    return best


@dataclass(frozen=True)
class SummedHeight:
    """What :func:`search_height_over` found."""

    offset_m: float
    """The move along the turn axis to the summed loss's minimum."""
    kept: list[int]
    """The draws whose loss was finite somewhere along the axis: those summed."""
    leave_one_out_m: list[float]
    """Per kept draw, the summed minimum with that draw left out (empty with one kept)."""

    @property
    def standard_error_m(self) -> float:
        """The jackknife standard error of :attr:`offset_m` over the draws (0 with one)."""
        n = len(self.leave_one_out_m)
        if n < 2:
            return 0.0
        mean = sum(self.leave_one_out_m) / n
        return math.sqrt((n - 1) / n * sum((x - mean) ** 2 for x in self.leave_one_out_m))


def search_height_over(
    cal: SoacCalibrator,
    lid: str,
    usable: list[str],
    nerfs: Sequence[tuple[VolumeRenderer, VisibilityGrid]],
    gen: torch.Generator,
) -> SummedHeight:
    """Move LiDAR ``lid`` along :func:`turn_axis` to where its NeRF registration loss on
    ``cfg.polish_lidar_rays`` fixed rays, summed over ``nerfs`` (the reference NeRF's
    draws, put in place in turn), is lowest within ``cfg.polish_lidar_height_m``: every
    :data:`COARSE_STEP_M`, then every :data:`FINE_STEP_M` within :data:`SUMMED_FINE_M` of
    the best, the minimum placed between grid points by a parabola through its neighbours.
    The same with each draw left out gives the jackknife's spread. Leaves the reference
    NeRF at the last draw (the caller restores it); the fields must be frozen."""
    cfg = cal.cfg
    ref = cal.reference
    loss_at, move = _loss_along(cal, lid, usable, gen)
    span = cfg.polish_lidar_height_m
    table: dict[float, list[float]] = {}

    def evaluate(offsets: list[float]) -> None:
        todo = [x for x in offsets if abs(x) <= span + 1e-9 and x not in table]
        for x in todo:
            table[x] = []
        for renderer, grid in nerfs:
            cal.renderers[ref], cal.grids[ref] = renderer, grid
            for x in todo:
                table[x].append(loss_at(x))

    n = math.floor(span / COARSE_STEP_M + 1e-9)
    evaluate([round(k * COARSE_STEP_M, 6) for k in range(-n, n + 1)])
    kept = [i for i in range(len(nerfs)) if any(math.isfinite(v[i]) for v in table.values())]
    if not kept:
        move(0.0)
        return SummedHeight(0.0, [], [])
    coarse = _vertex(table, kept)
    m = round(SUMMED_FINE_M / FINE_STEP_M)
    evaluate([round(_snap(coarse) + k * FINE_STEP_M, 6) for k in range(-m, m + 1)])
    best = _vertex(table, kept)
    loo = [_vertex(table, [i for i in kept if i != j]) for j in kept] if len(kept) > 1 else []
    move(best)
    return SummedHeight(best, kept, loo)


def _snap(x: float) -> float:
    return round(x / FINE_STEP_M) * FINE_STEP_M


def _vertex(table: dict[float, list[float]], draws: list[int]) -> float:
    """Where the loss summed over ``draws`` is lowest among the offsets of ``table``,
    refined by the parabola through that offset and its neighbours on either side."""
    xs = sorted(table)
    ys = [sum(table[x][i] for i in draws) for x in xs]
    i = min(range(len(xs)), key=lambda k: ys[k] if math.isfinite(ys[k]) else math.inf)
    if not 0 < i < len(xs) - 1 or not all(map(math.isfinite, ys[i - 1 : i + 2])):
        return xs[i]
    (x0, x1, x2), (y0, y1, y2) = xs[i - 1 : i + 2], ys[i - 1 : i + 2]
    # Vertex of the parabola through three points, spaced evenly or not.
    num = (x1 - x0) ** 2 * (y1 - y2) - (x1 - x2) ** 2 * (y1 - y0)
    den = (x1 - x0) * (y1 - y2) - (x1 - x2) * (y1 - y0)
    if den >= 0:  # Not convex there (den < 0 for a minimum between its neighbours).
        return x1
    return min(max(x1 - 0.5 * num / den, x0), x2)


def grid_minimum(loss: Callable[[float], float], span_m: float) -> float:
    """The offset within ``±span_m`` where ``loss`` is lowest: every
    :data:`COARSE_STEP_M`, then every :data:`FINE_STEP_M` between the best's neighbours;
    0 where no offset has a finite loss (no ray crossed seen space)."""
    n = math.floor(span_m / COARSE_STEP_M + 1e-9)
    coarse = {k * COARSE_STEP_M: loss(k * COARSE_STEP_M) for k in range(-n, n + 1)}
    best = min(coarse, key=coarse.__getitem__)
    if not math.isfinite(coarse[best]):
        return 0.0
    m = round(COARSE_STEP_M / FINE_STEP_M)
    fine = (best + k * FINE_STEP_M for k in range(-m + 1, m))
    return min((x for x in fine if abs(x) <= span_m + 1e-9), key=loss)
