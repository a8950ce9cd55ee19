"""Stage 2, registration against the frozen fields: every sensor registered once more against
the final NeRFs, which no longer change (the config's ``polish_*`` settings).

During training every registration step aims at NeRFs that the next step changes, and by the
last epochs the calibration's learning rate is a tenth of its start: along directions where
the loss is nearly flat the estimate trails the NeRFs. Registered against the frozen final
NeRFs, starting again at the run's first learning rate, a camera settles in their minimum and
can leave a second one. DSSIM weighs more here (``polish_w_dssim``): structure, not the NeRFs'
blurred colour, places a camera.

What this registration is left with is then mostly the draw of the reference NeRF:
``polish_reference_draws`` repeats it against fresh ones and combines the ends
(:mod:`soac.calib.reference_draws`). Each LiDAR's height, which its scans cannot see, is then
searched against the same NeRFs (:mod:`soac.calib.lidar_height`). Evidence: docs/optimizer.md.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, cast

import torch

from soac.calib.dataset import sample_patches
from soac.calib.descent import (
    MIN_RAY_SHARE,
    Descent,
    RegistrationStopped,
    descend,
    frozen_and_unseen,
    registered_cameras,
)
from soac.calib.lidar_height import search_height, search_height_over
from soac.calib.progress import StopCallback
from soac.calib.reference_draws import (
    DrawInputs,
    DrawSpread,
    End,
    combine_ends,
    delta_between,
    draw_seeds,
    end_of,
    summed_probe_step,
    train_reference_draws,
)
from soac.calib.run_control import RunControl

if TYPE_CHECKING:
    from soac.calib.soac_method import SoacCalibrator
    from soac.calib.trainer import Calibrator
    from soac.calib.visibility import VisibilityGrid
    from soac.nerf.renderer import VolumeRenderer

POLISH_SEED_OFFSET = 104729


@dataclass(frozen=True)
class FrozenRegistration:
    """What the registration against the frozen fields left."""

    sensors: list[str]
    """The sensors it registered (none where the method or the config has no such stage)."""
    draws: dict[str, DrawSpread]
    """Per sensor registered against several reference NeRF draws, what they left uncertain."""


def register_frozen(cal: Calibrator, control: RunControl) -> FrozenRegistration:
    """Run the stage once, after scene training: a resumed run that has passed it keeps
    what it found; a stop asked inside it restores the calibration, saves the checkpoint
    and raises :class:`soac.calib.progress.CalibrationStopped` (a resume registers again,
    the same way). Afterwards the fields render with every encoding level."""
    if cal.frozen_registered or not cal.registers_frozen:
        done = FrozenRegistration([], dict(cal.draws))
    else:
        control.emit(cal, "train", describe(cast("SoacCalibrator", cal)))
        registered = register_all(cast("SoacCalibrator", cal), control.should_stop)
        if registered is None:
            control.stop(cal)
        done = registered
        cal.frozen_registered = True
        control.save(cal)
    # The evidence and previews that follow render with every level.
    cal.set_coarse_to_fine(None)
    return done


def describe(cal: SoacCalibrator) -> str:
    """Words for the progress event that opens the stage."""
    cfg = cal.cfg
    who = []
    if cfg.polish_steps:
        who.append("each camera")
    if cfg.polish_lidar_height_m and cal.lidars:
        who.append("each LiDAR's height")
    words = f"registration against the frozen NeRFs: {' and '.join(who) or 'nothing'}"
    draws = cfg.polish_reference_draws
    if draws > 1:
        where = "beside the run" if cal.draw_process is not None else "now"
        words += f", over {draws} draws of the reference NeRF ({draws - 1} trained {where})"
    return words


def _polish_once(
    cal: SoacCalibrator, sensors: Polished, usable: list[str], should_stop: StopCallback | None
) -> None:
    cfg = cal.cfg
    # Every draw sees the same patches and LiDAR rays: only the NeRF differs between ends.
    gen = torch.Generator().manual_seed(cfg.seed + POLISH_SEED_OFFSET)
    how = dataclasses.replace(
        Descent.over_the_run(cfg, usable, gen, should_stop, cfg.polish_steps),
        w_dssim=cfg.polish_w_dssim,
    )
    for cid in sensors.cameras:
        descend(cal, cid, how)
    lidar_gen = torch.Generator().manual_seed(cfg.seed + POLISH_SEED_OFFSET + 1)
    for lid in sensors.lidars:
        if should_stop is not None and should_stop():
            raise RegistrationStopped
        search_height(cal, lid, usable, lidar_gen)


@dataclass(frozen=True)
class Polished:
    """The sensors a polish registers."""

    cameras: list[str]
    lidars: list[str]

    @classmethod
    def of(cls, cal: SoacCalibrator, usable: list[str]) -> Polished:
        """Every non-reference camera with a NeRF among ``usable`` (where
        ``polish_steps``) and every LiDAR with one (where ``polish_lidar_height_m``)."""
        cfg = cal.cfg
        searched = cfg.polish_lidar_height_m > 0 and any(n in usable for n in cal.lidar_nerfs)
        return cls(
            registered_cameras(cal, usable) if cfg.polish_steps else [],
            list(cal.lidars) if searched else [],
        )

    def redrawn(self, cal: SoacCalibrator, usable: list[str]) -> Polished:
        """Those registered against the reference's NeRF: those its draws move."""
        if cal.reference not in usable:
            return Polished([], [])
        return Polished(
            [c for c in self.cameras if cal.reference in cal.camera_nerfs[c]],
            self.lidars if cal.reference in cal.lidar_nerfs else [],
        )

    @property
    def ids(self) -> list[str]:
        return [*self.cameras, *self.lidars]


class DrawSource:
    """Draws ``1..count`` of the reference NeRF, as stage 2 asks for them in turn: from the
    process that trained them beside the run (:mod:`soac.calib.draw_process`) where there
    is one and it succeeded, else trained now, every draw still missing at once as one
    ensemble (:func:`soac.calib.reference_draws.train_reference_draws`). Each draw trained
    here is handed out with torch's generators as that training left them, so that the
    registration against it draws the same jitter whichever draw it is."""

    def __init__(self, cal: SoacCalibrator, count: int) -> None:
        self.cal = cal
        self.count = count
        self._trained: dict[int, tuple[VolumeRenderer, VisibilityGrid]] = {}
        self._rng: tuple[torch.Tensor, list[torch.Tensor] | None] | None = None

    def get(
        self, k: int, should_stop: StopCallback | None
    ) -> tuple[VolumeRenderer, VisibilityGrid]:
        """Draw ``k``, frozen; raises :class:`RegistrationStopped` when ``should_stop``
        asks while it waits or trains."""
        cal = self.cal
        if k not in self._trained:
            if cal.draw_process is not None:
                drawn = cal.draw_process.get(k, should_stop)
                if drawn is not None:
                    return drawn
            missing = list(range(k, self.count + 1))
            seeds = [draw_seeds(cal.cfg.seed, j) for j in missing]
            drawn_all = train_reference_draws(DrawInputs.of(cal), seeds, should_stop)
            self._trained.update(zip(missing, drawn_all, strict=True))
            cuda = torch.cuda.get_rng_state_all() if cal.device.type == "cuda" else None
            self._rng = (torch.get_rng_state(), cuda)
        assert self._rng is not None
        torch.set_rng_state(self._rng[0])
        if self._rng[1] is not None:
            torch.cuda.set_rng_state_all(self._rng[1])
        return self._trained.pop(k)


def draws_needed(cal: SoacCalibrator) -> int:
    """How many reference NeRFs the polish will train (draws 1 and on; 0: none): only
    where it polishes and some sensor it polishes registers against the reference's."""
    cfg = cal.cfg
    if not cfg.polishes or cfg.polish_reference_draws < 2:
        return 0
    usable = cal.usable_nerfs(cfg.epochs - 1)
    if not Polished.of(cal, usable).redrawn(cal, usable).ids:
        return 0
    return cfg.polish_reference_draws - 1


def register_all(
    cal: SoacCalibrator, should_stop: StopCallback | None = None
) -> FrozenRegistration | None:
    """``cfg.polish_steps`` registration steps of every non-reference camera alone, the
    learning rate falling from the run's first to its last, then every LiDAR's height
    searched (:mod:`soac.calib.lidar_height`), the fields frozen; with
    ``cfg.polish_reference_draws`` above 1, repeated from the same start against that many
    reference NeRFs less one drawn afresh, and the ends of the cameras registered against
    it combined (:mod:`soac.calib.reference_draws`; centred by :func:`centre_by_loss` where their
    medoid leaves one out), the LiDARs registered against it searched once more over the
    loss summed over the draws (:func:`_summed_height`); the other sensors keep their end
    against the run's NeRFs. Where ``cfg.quality``, each combined camera's spread also keeps
    the quality probe's optimum over its kept draws (:func:`_probed`), which needs them all.
    Returns what it did, or ``None`` when ``should_stop`` interrupted it, with the
    calibration and the NeRFs as they were before."""
    cfg = cal.cfg
    usable = cal.usable_nerfs(cfg.epochs - 1)
    ref = cal.reference
    calib_state = copy.deepcopy(cal.calib.state_dict())
    run_nerf = cal.renderers[ref], cal.grids[ref]
    sensors = Polished.of(cal, usable)
    redrawn = sensors.redrawn(cal, usable)
    # The LiDARs are searched over every draw at once, after the draws: not in each.
    each_draw = Polished(redrawn.cameras, [])
    starts = {lid: end_of(cal, lid) for lid in redrawn.lidars}
    ends: dict[str, list[End]] = {s: [] for s in each_draw.ids}
    # The sensors no draw moves, where the polish against the run's NeRF left them: each
    # draw's polish starts again from the state before the polish.
    first: dict[str, End] = {}
    nerfs: list[tuple[VolumeRenderer, VisibilityGrid]] = []
    combined: dict[str, tuple[End, DrawSpread]] = {}
    try:
        with frozen_and_unseen(cal):
            try:
                rounds = cfg.polish_reference_draws if redrawn.ids else 1
                source = DrawSource(cal, rounds - 1)
                for k in range(rounds):
                    if k > 0:
                        cal.renderers[ref], cal.grids[ref] = source.get(k, should_stop)
                        cal.calib.load_state_dict(calib_state)
                    nerfs.append((cal.renderers[ref], cal.grids[ref]))
                    _polish_once(cal, sensors if k == 0 else each_draw, usable, should_stop)
                    if k == 0 and rounds > 1:
                        first = {s: end_of(cal, s) for s in sensors.ids if s not in ends}
                    for sid in each_draw.ids:
                        ends[sid].append(end_of(cal, sid))
                if rounds > 1:
                    # Inside the frozen block: a disagreement is settled through the draws.
                    combined = {s: _combine(cal, s, ends[s], nerfs, usable) for s in ends}
                    if cfg.quality:
                        combined = {s: _probed(cal, s, *c, nerfs) for s, c in combined.items()}
                    gen = torch.Generator().manual_seed(cfg.seed + POLISH_SEED_OFFSET + 1)
                    for lid in redrawn.lidars:
                        if should_stop is not None and should_stop():
                            raise RegistrationStopped
                        _set(cal, lid, starts[lid])
                        combined[lid] = _summed_height(cal, lid, usable, nerfs, gen, first[lid])
            finally:
                # Inside the frozen block, so that leaving it makes the run's NeRF trainable.
                cal.renderers[ref], cal.grids[ref] = run_nerf
    except RegistrationStopped:
        cal.calib.load_state_dict(calib_state)
        return None
    for sid, end in first.items():
        _set(cal, sid, end)
    for sid, (end, _) in combined.items():
        _set(cal, sid, end)
    cal.draws = {sid: spread for sid, (_, spread) in combined.items()}
    return FrozenRegistration(sensors.ids, dict(cal.draws))


def _set(cal: SoacCalibrator, sid: str, end: End) -> None:
    cal.calib.set_rotation(sid, end.rotation)
    cal.calib.set_translation(sid, end.translation)
    cal.calib.set_time_offset(sid, end.time_offset_s)


def _probed(
    cal: SoacCalibrator,
    cid: str,
    end: End,
    spread: DrawSpread,
    nerfs: list[tuple[VolumeRenderer, VisibilityGrid]],
) -> tuple[End, DrawSpread]:
    """``spread`` with the quality probe's optimum over the kept draws, measured from the
    combined ``end`` (:mod:`soac.calib.reference_draws`), where the assessment will need it."""
    _set(cal, cid, end)
    kept = [k for k in range(len(nerfs)) if k not in spread.left_out]
    step = summed_probe_step(cal, cid, nerfs, kept)
    return end, dataclasses.replace(spread, summed_probe_step=step)


def _summed_height(
    cal: SoacCalibrator,
    lid: str,
    usable: list[str],
    nerfs: list[tuple[VolumeRenderer, VisibilityGrid]],
    gen: torch.Generator,
    own: End,
) -> tuple[End, DrawSpread]:
    """LiDAR ``lid``'s height searched from where it is over the loss summed over
    ``nerfs``, and what the draws leave of it; ``own`` is its end against the run's NeRF,
    draw 0, which the assessment's probes render through. ``gen`` draws the rays as draw
    0's search drew them (the LiDARs in the same order), so that only the NeRFs differ."""
    found = search_height_over(cal, lid, usable, nerfs, gen)
    end = end_of(cal, lid)
    left_out = [i for i in range(len(nerfs)) if i not in found.kept]
    spread = DrawSpread(
        draws=len(nerfs),
        left_out=left_out,
        # The search moves the translation alone.
        rotation_deg=0.0,
        translation_cm=100 * found.standard_error_m,
        time_ms=0.0,
        farthest_deg=0.0,
        farthest_cm=0.0,
        run_end_delta=None if 0 in left_out else delta_between(end, own),
        centre=None,
        centred_by="summed",
    )
    return end, spread


def _combine(
    cal: SoacCalibrator,
    sid: str,
    ends: list[End],
    nerfs: list[tuple[VolumeRenderer, VisibilityGrid]],
    usable: list[str],
) -> tuple[End, DrawSpread]:
    """``ends`` combined around their medoid or, where that leaves one out (some draw
    ended in another minimum) and ``sid`` is a camera, around :func:`centre_by_loss`."""
    cfg = cal.cfg
    end, spread = combine_ends(ends, cfg.polish_outlier_deg, cfg.polish_outlier_cm)
    if not spread.left_out or sid not in cal.cameras:
        return end, spread
    centre = centre_by_loss(cal, sid, ends, nerfs, usable)
    return combine_ends(ends, cfg.polish_outlier_deg, cfg.polish_outlier_cm, centre)


def centre_by_loss(
    cal: SoacCalibrator,
    cid: str,
    ends: list[End],
    nerfs: list[tuple[VolumeRenderer, VisibilityGrid]],
    usable: list[str],
) -> int:
    """The end of camera ``cid`` whose registration loss (the polish's, on fixed probe
    patches, the same jitter for every end) averaged over ``nerfs``, the reference NeRF's
    draws in turn, is lowest; among ends that keep at least :data:`MIN_RAY_SHARE` of the
    most probe rays in seen space, as a hop's. Leaves the camera at the last end and the
    reference NeRF at the last draw: the caller restores both.

    Why not the medoid alone: at the end of bench seed 3's training (Intel Xeon,
    2026-12-20) the front-left camera sat 5.1° / 71 cm off in a second minimum; polished
    against the run's NeRF it left it (0.26° / 8.5 cm), against both fresh draws it stayed
    (74.5 and 69.1 cm, 12 cm apart), so the medoid was a draw's end and the one that had
    left the minimum was the end left out."""
    cfg = cal.cfg
    ref = cal.reference
    gen = torch.Generator().manual_seed(cfg.seed + POLISH_SEED_OFFSET + 2)
    probe = sample_patches(cal.cameras[cid], cfg.hop_probe_patches, cfg.patch_size, gen)
    scores: list[tuple[float, int]] = []
    for end in ends:
        _set(cal, cid, end)
        total, rays = 0.0, 0
        for renderer, grid in nerfs:
            cal.renderers[ref], cal.grids[ref] = renderer, grid
            torch.manual_seed(cfg.seed + POLISH_SEED_OFFSET + 3)
            with torch.no_grad():
                reg = cal.camera_registration(cid, probe, usable, cfg.polish_w_dssim)
            if reg is not None:
                total, rays = total + float(reg.loss), rays + int(reg.rays)
        scores.append((total / len(nerfs) if rays else math.inf, rays))
    most = max(rays for _, rays in scores)
    seen = [i for i, (_, rays) in enumerate(scores) if rays and rays >= MIN_RAY_SHARE * most]
    return min(seen, key=lambda i: scores[i][0]) if seen else 0
