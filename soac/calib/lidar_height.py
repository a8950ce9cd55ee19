"""A LiDAR's height searched against the final NeRFs, where its own scans cannot see it.

On a drive in a plane the scan-to-scan consistency (:mod:`soac.calib.scan_match`) does not
constrain a LiDAR's translation along the axis the vehicle turns about (hand-eye
calibration's unobservable direction): its height. Only the NeRF surfaces do, and their
basin is narrow. At the end of bench seed 0 (cpu preset, a 2-core Intel Xeon), the
LiDAR sat 47 cm above the truth; along that axis its surface miss through the reference
NeRF, on fixed rays, had its lowest value 2-3 cm from the truth (0.839) and a second,
shallow minimum 37 cm above (0.855) behind a rise at 22 cm (0.857), while the scan term
fell by 0.03 over the same 80 cm towards the wrong side. Descending the sum stays where it
is. So the polish searches that axis alone, by the NeRF terms alone: every
:data:`COARSE_STEP_M` over the span, then every :data:`FINE_STEP_M` around the best.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import roma
import torch

from soac.calib.dataset import sample_lidar

if TYPE_CHECKING:
    from soac.calib.soac_method import SoacCalibrator

COARSE_STEP_M = 0.05
FINE_STEP_M = 0.01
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


def search_height(cal: SoacCalibrator, lid: str, usable: list[str], gen: torch.Generator) -> float:
    """Move LiDAR ``lid`` along :func:`turn_axis` to where its NeRF registration loss
    (its scans' term left out) on ``cfg.polish_lidar_rays`` fixed rays is lowest, within
    ``cfg.polish_lidar_height_m`` of where it is; returns the move (metres). The fields
    must be frozen, and the torch generators are left as the probes drew them (the polish
    restores them)."""
    cfg = cal.cfg
    axis = turn_axis(cal).to(cal.device)
    batch = sample_lidar(cal.lidars[lid], cfg.polish_lidar_rays, gen)
    start = cal.calib.extrinsic(lid)[:3, 3].detach().clone()

    def loss_at(offset: float) -> float:
        cal.calib.set_translation(lid, start + offset * axis)
        torch.manual_seed(PROBE_SEED)
        with torch.no_grad():
            reg = cal.lidar_registration(lid, batch, usable, gen, with_scans=False)
        return float("inf") if reg is None else float(reg[0])

    best = grid_minimum(loss_at, cfg.polish_lidar_height_m)
    cal.calib.set_translation(lid, start + best * axis)
    return best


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
