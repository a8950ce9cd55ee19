"""Reference NeRF draws: the polish repeated against fresh reference NeRFs, its ends combined.

Where every other camera registers against the reference camera's NeRF alone (the ``cpu``
preset), the polish's end is mostly set by the draw of that one NeRF. So each draw is a fresh
NeRF trained on the reference images, every camera that registers against the reference is
polished against it from the same start, an end far from the others (in rotation or
translation) is left out, and the rest are averaged: rotation by the projection of the mean
rotation matrix onto SO(3), translation and time offset arithmetically. Their spread is what
the draw of the NeRF leaves uncertain.

Far from the others means far from the medoid only while most draws find the right minimum.
Where the training ends in a second minimum, most polishes can stay in it and one leave it; so
where the medoid leaves an end out, the centre is the end whose registration loss, averaged
over every draw's NeRF, is lowest (:func:`soac.calib.frozen_registration.centre_by_loss`). Evidence:
docs/optimizer.md ("Cameras").

A probe through one draw, the run's own, measures how far that draw's end lies from what that
NeRF prefers, not how far the mean lies from what the draws prefer together (the draws'
standard error already counts the first). So the quality probe's offset is measured as the
estimate was made (:func:`summed_probe_step`): the Gauss-Newton step of the probe's residuals
summed over the kept draws' NeRFs, from the mean, computed at the end of the registration
against the frozen fields, the one time every draw's NeRF is at hand.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, Literal

import roma
import torch

from soac.calib.dataset import CameraData, PatchBatch, camera_rays, sample_patches
from soac.calib.descent import RegistrationStopped
from soac.calib.field_setup import FieldSetup
from soac.calib.probes import Probe, camera_probe, optimum_step
from soac.calib.progress import StopCallback
from soac.calib.visibility import VisibilityGrid
from soac.geometry.se3 import rotation_angle_deg
from soac.nerf.ensemble import EnsembleRenderer, stack_renderers, stackable
from soac.nerf.renderer import RenderOutput, VolumeRenderer

if TYPE_CHECKING:
    from soac.calib.soac_method import SoacCalibrator
    from soac.calib.trainer import Calibrator

DRAW_TORCH_SEED_OFFSET = 6151
DRAW_PATCH_SEED_OFFSET = 4242
"""Draw ``k`` of a run seeded ``seed`` takes its initial weights and sampling jitter from
torch seed ``seed + DRAW_TORCH_SEED_OFFSET + k``, its patches from a generator seeded
``seed + DRAW_PATCH_SEED_OFFSET + k``: apart from the run's, and from each other."""


@dataclass(frozen=True)
class End:
    """Where one polish left a camera."""

    rotation: torch.Tensor
    """``R_ref_s`` ``(3, 3)``, float64."""
    translation: torch.Tensor
    """``t_ref_s`` ``(3,)`` in metres, float64."""
    time_offset_s: float


@dataclass(frozen=True)
class DrawSpread:
    """What the reference NeRF draws left of one camera's estimate."""

    draws: int
    """Polishes combined or left out, the run's own NeRF included."""
    left_out: list[int]
    """Draws (0: the run's NeRF) whose end lay too far from the others to be averaged."""
    rotation_deg: float
    translation_cm: float
    time_ms: float
    """The standard error of the kept ends' mean, per group (0 with one end kept)."""
    farthest_deg: float
    farthest_cm: float
    """How far the farthest end left out lay from the central end (0 with none)."""
    run_end_delta: list[float] | None = None
    """The ``Δ`` (rotation vector rad, translation m, time s, applied as
    :func:`soac.calib.probes.delta_to` has it) from the mean to the end against the run's
    own NeRF, draw 0: the NeRF the assessment's probes render through. ``None`` where that
    end was left out, or in a checkpoint from before this was kept."""
    centre: int | None = None
    """The draw whose end the others were measured from; ``None`` where none was (a
    LiDAR's summed height) or in a checkpoint from before this was kept."""
    centred_by: Literal["medoid", "loss", "summed"] = "medoid"
    """``medoid``: the end nearest the others; ``loss``: the ends disagreed, and the centre
    is the end whose registration loss, averaged over every draw's NeRF, was lowest;
    ``summed``: a LiDAR's height, searched once over the loss summed over the draws
    (:func:`soac.calib.lidar_height.search_height_over`), its standard error the
    jackknife's over the draws and no end left out but for a draw without a finite loss."""
    summed_probe_step: list[float] | None = None
    """A camera's ``Δ`` (as ``run_end_delta``; six entries where its time offset is not
    estimated) from the mean to the optimum of the quality probe summed over the kept
    draws' NeRFs (:func:`summed_probe_step`): how far the estimate lies from what the draws
    prefer together. ``None`` for a LiDAR, where ``quality`` is off, or in a checkpoint from
    before this was kept."""

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def describe(self) -> str:
        kept = self.draws - len(self.left_out)
        if self.centred_by == "summed":
            return (
                f"height searched over its registration loss summed over {kept} of "
                f"{self.draws} draws of the reference NeRF (leave-one-draw-out standard "
                f"error {self.translation_cm:.3g} cm)"
            )
        text = (
            f"polished against {self.draws} draws of the reference NeRF, {kept} ends averaged "
            f"(standard error {self.rotation_deg:.3g}° / {self.translation_cm:.3g} cm / "
            f"{self.time_ms:.3g} ms)"
        )
        if self.left_out:
            text += (
                f"; {len(self.left_out)} left out, up to {self.farthest_deg:.2g}° / "
                f"{self.farthest_cm:.0f} cm from the others (another minimum)"
            )
        if self.centred_by == "loss":
            text += (
                f"; the ends disagreed, and draw {self.centre}'s, with the lowest registration "
                "loss over every draw's NeRF, was taken as the centre"
            )
        return text


def draw_seeds(seed: int, k: int) -> tuple[int, int]:
    """Draw ``k``'s torch seed and patch seed in a run seeded ``seed``."""
    return seed + DRAW_TORCH_SEED_OFFSET + k, seed + DRAW_PATCH_SEED_OFFSET + k


@dataclass(frozen=True)
class DrawInputs:
    """What training a reference NeRF draw reads from the run; picklable, so that a process
    of its own can train the draws while the run trains (:mod:`soac.calib.draw_process`)."""

    field_setup: FieldSetup
    camera: CameraData
    """The reference camera's images, masks and ray directions."""
    poses: torch.Tensor
    """``(N, 4, 4)`` ``T_world_ref`` at the reference camera's frames: the reference never
    moves, so they are those every step of the run renders it from."""

    @classmethod
    def of(cls, cal: Calibrator) -> DrawInputs:
        camera = cal.cameras[cal.reference]
        with torch.no_grad():
            poses = cal.calib.poses(cal.reference, camera.t_rel, detach=True).detach().clone()
        return cls(cal.field_setup, camera, poses)


def _schedule(
    field_setup: FieldSetup, renderer: VolumeRenderer, opt: torch.optim.Optimizer, step: int
) -> None:
    """What a NeRF's training ``step`` sets before it renders: the learning rate, the
    encoding levels on, the proposal sampling's warm-up; the gradients cleared."""
    for group in opt.param_groups:
        group["lr"] = field_setup.lr(step)
    field_setup.set_coarse_to_fine(step, [renderer])
    renderer.anneal = min(1.0, step / max(field_setup.cfg.proposal_warmup_steps, 1))
    opt.zero_grad(set_to_none=True)


def field_step(
    field_setup: FieldSetup,
    renderer: VolumeRenderer,
    opt: torch.optim.Optimizer,
    grid: VisibilityGrid,
    poses: torch.Tensor,
    camera: CameraData,
    patches: PatchBatch,
    step: int,
) -> None:
    """Training ``step`` of one camera's NeRF on ``patches`` seen from ``poses`` ``(N, 4,
    4)`` (``T_world_cam`` per frame): the schedules at ``step``, the photometric, DSSIM,
    smoothness and proposal losses, one optimiser step, the visibility grid marked. It
    reads nothing back to the host (tests/calib/test_host_sync.py), so a GPU runs it
    without waiting."""
    _schedule(field_setup, renderer, opt, step)
    o, d = camera_rays(poses, camera, patches)
    out = renderer(o, d, train=True, interlevel=True)
    loss, _ = field_setup.patch_loss(out, patches)
    (loss + field_setup.regularizer(out)).backward()
    opt.step()
    grid.mark(out.points, out.transmittance)


def train_reference_draw(
    inputs: DrawInputs,
    torch_seed: int,
    patch_seed: int,
    should_stop: StopCallback | None = None,
) -> tuple[VolumeRenderer, VisibilityGrid]:
    """A fresh reference NeRF, frozen, and its visibility grid, trained as the run trains
    the reference camera's (as many patches a step, the same learning-rate decay, proposal
    warm-up and grid rebuilds) on the reference images alone: its initial weights and
    sampling jitter from ``torch_seed``, its patches from ``patch_seed``. Changes torch's
    global generator: call it where that is restored afterwards. Raises
    :class:`RegistrationStopped` when ``should_stop`` asks."""
    field_setup, camera = inputs.field_setup, inputs.camera
    cfg = field_setup.cfg
    torch.manual_seed(torch_seed)
    renderer = field_setup.make_renderer()
    opt = field_setup.optimizer([renderer])
    grid = VisibilityGrid(cfg.visibility_resolution, field_setup.device)
    gen = torch.Generator().manual_seed(patch_seed)
    total = cfg.total_steps
    rebuild = cfg.steps_per_epoch * cfg.visibility_rebuild_epochs
    for step in range(total):
        if should_stop is not None and should_stop():
            raise RegistrationStopped
        if step > 0 and step % rebuild == 0:
            grid.reset()
        patches = sample_patches(camera, cfg.patches_per_camera, cfg.patch_size, gen)
        field_step(field_setup, renderer, opt, grid, inputs.poses, camera, patches, step)
    field_setup.set_coarse_to_fine(None, [renderer])
    renderer.requires_grad_(False)
    return renderer, grid


def _rows(out: RenderOutput, start: int, stop: int) -> RenderOutput:
    """The rays ``start`` to ``stop - 1`` of a render (its proposal loss left whole)."""
    return RenderOutput(
        out.rgb[start:stop],
        out.depth[start:stop],
        out.acc[start:stop],
        out.weights[start:stop],
        out.points[start:stop],
        out.transmittance[start:stop],
        out.interlevel,
        out.distances[start:stop],
        out.edges[start:stop],
    )


def ensemble_step(
    field_setup: FieldSetup,
    ensemble: EnsembleRenderer,
    opt: torch.optim.Optimizer,
    grids: list[VisibilityGrid],
    poses: torch.Tensor,
    camera: CameraData,
    patches: list[PatchBatch],
    step: int,
) -> None:
    """:func:`field_step` for every member of ``ensemble`` at once, member ``k`` on
    ``patches[k]`` (each the same size), its visibility grid ``grids[k]``: one render of
    every member's rays, each member's loss its own (the proposal and distortion losses,
    means over every ray, counted once per member)."""
    _schedule(field_setup, ensemble, opt, step)
    rays = [camera_rays(poses, camera, p) for p in patches]
    o = torch.cat([r[0] for r in rays])
    d = torch.cat([r[1] for r in rays])
    out = ensemble(o, d, train=True, interlevel=True)
    per = rays[0][0].shape[0]
    total = len(patches) * field_setup.regularizer(out)
    for k, batch in enumerate(patches):
        loss, _ = field_setup.patch_loss(_rows(out, k * per, (k + 1) * per), batch)
        total = total + loss
    total.backward()
    opt.step()
    for k, grid in enumerate(grids):
        grid.mark(out.points[k * per : (k + 1) * per], out.transmittance[k * per : (k + 1) * per])


def train_reference_draws(
    inputs: DrawInputs,
    seeds: list[tuple[int, int]],
    should_stop: StopCallback | None = None,
) -> list[tuple[VolumeRenderer, VisibilityGrid]]:
    """The draws of :func:`train_reference_draw` for every ``(torch seed, patch seed)`` of
    ``seeds``, trained at once as one ensemble (:mod:`soac.nerf.ensemble`): each member
    starts from the weights its own seed gives and draws its own patches, so the members
    are the draws trained alone but for their sampling jitter, drawn for all together.
    Falls back to one after another where the fields do not stack (a hash grid)."""
    field_setup, camera = inputs.field_setup, inputs.camera
    cfg = field_setup.cfg
    members = []
    for torch_seed, _ in seeds:
        torch.manual_seed(torch_seed)
        members.append(field_setup.make_renderer())
    if len(seeds) < 2 or not stackable(members):
        return [train_reference_draw(inputs, *s, should_stop) for s in seeds]
    # The jitter follows the members' initial weights in torch's stream.
    ensemble = stack_renderers(members)
    opt = field_setup.optimizer([ensemble])
    grids = [VisibilityGrid(cfg.visibility_resolution, field_setup.device) for _ in seeds]
    gens = [torch.Generator().manual_seed(patch_seed) for _, patch_seed in seeds]
    rebuild = cfg.steps_per_epoch * cfg.visibility_rebuild_epochs
    for step in range(cfg.total_steps):
        if should_stop is not None and should_stop():
            raise RegistrationStopped
        if step > 0 and step % rebuild == 0:
            for grid in grids:
                grid.reset()
        patches = [sample_patches(camera, cfg.patches_per_camera, cfg.patch_size, g) for g in gens]
        ensemble_step(field_setup, ensemble, opt, grids, inputs.poses, camera, patches, step)
    field_setup.set_coarse_to_fine(None, [ensemble])
    out = []
    for k, grid in enumerate(grids):
        renderer = ensemble.member(k)
        field_setup.set_coarse_to_fine(None, [renderer])
        renderer.requires_grad_(False)
        out.append((renderer, grid))
    return out


def end_of(cal: SoacCalibrator, cid: str) -> End:
    with torch.no_grad():
        T = cal.calib.extrinsic(cid).detach().double().cpu()
        dt = float(cal.calib.time_offset(cid))
    return End(T[:3, :3].clone(), T[:3, 3].clone(), dt)


def _central(ends: list[End]) -> int:
    """The end with the least summed rotation angle (degrees) plus translation distance
    (decimetres) to the others: a medoid, so one end far off cannot be the centre."""

    def cost(i: int) -> float:
        return sum(
            float(rotation_angle_deg(ends[i].rotation, e.rotation))
            + 10 * float((ends[i].translation - e.translation).norm())
            for e in ends
        )

    return min(range(len(ends)), key=cost)


def combine_ends(
    ends: list[End], outlier_deg: float, outlier_cm: float, centre_by_loss: int | None = None
) -> tuple[End, DrawSpread]:
    """The kept ends' mean and their spread. An end more than ``outlier_deg`` in rotation
    or ``outlier_cm`` in translation from the central end is left out. The central end is
    the medoid, or ``centre_by_loss`` where the caller chose it by registration loss
    (:func:`soac.calib.frozen_registration.polish`, where the ends disagree)."""
    if not ends:
        raise ValueError("no ends to combine")
    if centre_by_loss is not None and not 0 <= centre_by_loss < len(ends):
        raise ValueError(f"centre_by_loss {centre_by_loss}: not one of {len(ends)} ends")
    index = _central(ends) if centre_by_loss is None else centre_by_loss
    centre = ends[index]
    kept: list[End] = []
    left_out: list[int] = []
    far_deg = far_cm = 0.0
    for i, e in enumerate(ends):
        deg = float(rotation_angle_deg(centre.rotation, e.rotation))
        cm = 100 * float((centre.translation - e.translation).norm())
        if deg > outlier_deg or cm > outlier_cm:
            left_out.append(i)
            far_deg, far_cm = max(far_deg, deg), max(far_cm, cm)
        else:
            kept.append(e)
    rotations = torch.stack([e.rotation for e in kept])
    R = roma.special_procrustes(rotations.mean(dim=0))
    t = torch.stack([e.translation for e in kept]).mean(dim=0)
    dt = sum(e.time_offset_s for e in kept) / len(kept)
    n = len(kept)

    def standard_error(values: list[float]) -> float:
        # Sample variance (n - 1) of the ends around their mean, over n for the mean's.
        if n < 2:
            return 0.0
        return math.sqrt(sum(v * v for v in values) / (n - 1) / n)

    spread = DrawSpread(
        draws=len(ends),
        left_out=left_out,
        rotation_deg=standard_error([float(rotation_angle_deg(R, e.rotation)) for e in kept]),
        translation_cm=standard_error([100 * float((e.translation - t).norm()) for e in kept]),
        time_ms=standard_error([1e3 * (e.time_offset_s - dt) for e in kept]),
        farthest_deg=far_deg,
        farthest_cm=far_cm,
        run_end_delta=None if 0 in left_out else delta_between(End(R, t, dt), ends[0]),
        centre=index,
        centred_by="medoid" if centre_by_loss is None else "loss",
    )
    return End(R, t, dt), spread


def delta_between(start: End, end: End) -> list[float]:
    """``Δ`` from ``start`` to ``end``: the rotation left-multiplied, as the probes apply it."""
    rot = roma.rotmat_to_rotvec(end.rotation @ start.rotation.T)
    return [
        *rot.tolist(),
        *(end.translation - start.translation).tolist(),
        end.time_offset_s - start.time_offset_s,
    ]


SUMMED_PROBE_SEED_OFFSET = 7_654_323
"""The summed probe's patches, apart from the assessment's and the training's."""


def summed_probe_step(
    cal: SoacCalibrator,
    cid: str,
    nerfs: list[tuple[VolumeRenderer, VisibilityGrid]],
    kept: list[int],
) -> list[float] | None:
    """The step ``Δ`` (rotation vector rad, translation m, time s; six entries where the
    camera's time offset is not estimated) from camera ``cid``'s current pose to the
    optimum of ``cfg.quality_patches`` photometric patches rendered through each of the
    reference NeRF draws ``nerfs[k]``, ``k`` in ``kept``, in the reference's place, summed;
    ``None`` where no probe has data. Leaves the reference NeRF at the last draw: the caller
    restores it; the fields must be frozen."""
    cfg = cal.cfg
    ref = cal.reference
    cam = cal.cameras[cid]
    gen = torch.Generator().manual_seed(cfg.seed + SUMMED_PROBE_SEED_OFFSET)
    patches = sample_patches(cam, cfg.quality_patches, cfg.patch_size, gen)
    probes: list[Probe] = []
    for k in kept:
        cal.renderers[ref], cal.grids[ref] = nerfs[k]
        # Targets hold the renderer they were made with: made after the swap, each probe
        # renders through its draw.
        probes += [
            camera_probe(cal.calib, cam, t, patches, cfg.visibility_min_fraction)
            for t in cal.registration_targets(cid)
        ]
    step = optimum_step(probes, cal.calib.learns_time(cid))
    return None if step is None else [float(x) for x in step]
