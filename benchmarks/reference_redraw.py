"""How much of a camera's error is the draw of the reference camera's NeRF.

In the ``cpu`` preset every other sensor is registered against the reference camera's NeRF
alone, and that NeRF learns from the reference images alone: nothing the other sensors do
reaches it. So the polish's end, given where training left the cameras, is set by that one
NeRF. This script trains one bench seed (``soac bench``'s log, priors and preset, the
assessment off, one thread) and keeps its state before the polish; then, for each draw,
trains a fresh reference NeRF on the reference images with the run's schedule and that
torch seed (``soac.calib.reference_draws.train_reference_draw``, which the polish's own draws use),
puts it in place of the run's, polishes against it alone, and prints every camera's error.
The README's table of draws was measured before that function moved into the library, with
its learning rate falling over ``total`` steps rather than ``total - 1``: the same draws now
end a little differently.

    .venv/bin/python benchmarks/reference_redraw.py OUT --seed 0 --draws 1000,2024

``--from-truth`` starts the run at the ground truth instead of the seed's perturbed priors
(the seed still seeds the run): where training and the polish take a camera that starts
where it should end. Every epoch's errors are printed as the run goes.

Run it alone on the machine (see this folder's README). A seed's training takes 8 minutes
on 2 cores, each draw about 2 more.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import torch

from soac.bench.protocol import BenchSpec
from soac.calib import make_config
from soac.calib.frozen_registration import register_all
from soac.calib.progress import ProgressEvent
from soac.calib.reference_draws import DRAW_PATCH_SEED_OFFSET, DrawInputs, train_reference_draw
from soac.calib.run_control import RunControl
from soac.calib.soac_method import SoacCalibrator
from soac.calibration import Calibration, calibration_from
from soac.evaluate import calibration_errors
from soac.log import DriveLog, copy_log, read_log
from soac.perturb import perturb_manifest
from soac.pipeline import run_stages
from soac.synth import generate

BENCH = BenchSpec()
"""The protocol bench's log and perturbation, so a seed here is that bench's seed."""


def seed_log(out: Path, seed: int, from_truth: bool) -> tuple[DriveLog, DriveLog]:
    """The bench's synthetic log and the log the run starts from (made once)."""
    if not (out / "log" / "manifest.json").is_file():
        generate(out / "log", BENCH.synth)
    clean = read_log(out / "log")
    return clean, start_log(clean, out, seed, from_truth)


def start_log(clean: DriveLog, out: Path, seed: int, from_truth: bool) -> DriveLog:
    """``clean`` with seed ``seed``'s perturbed priors (copied under ``out`` once), or with
    ``from_truth``, ``clean`` itself: a synthetic log's priors are its ground truth."""
    if from_truth:
        return clean
    seeded = out / f"seed{seed}"
    if not (seeded / "manifest.json").is_file():
        perturbed = perturb_manifest(
            clean.manifest, BENCH.rotation_deg, BENCH.translation_m, BENCH.time_ms, seed
        )
        copy_log(clean, seeded, perturbed)
    return read_log(seeded)


def calibrator(log: DriveLog, seed: int) -> SoacCalibrator:
    # One NeRF a polish: what is measured is each draw alone, not the preset's combination.
    overrides = {"quality": False, "device": "cpu", "seed": seed, "polish_reference_draws": 1}
    cfg = make_config(BENCH.preset, overrides)
    return SoacCalibrator(log, cfg)


def train_keeping_prepolish(
    log: DriveLog, seed: int, out: Path, truth: Calibration, tag: str
) -> SoacCalibrator:
    """The whole run, with its last epoch's checkpoint (taken before the polish) copied to
    ``out / f"prepolish_{tag}.pt"``; every epoch's errors printed."""
    cal = calibrator(log, seed)
    ckpt_dir = out / f"checkpoints_{tag}"

    def keep(ev: ProgressEvent) -> None:
        if ev.phase != "checkpoint":
            return
        report(f"{tag}, after epoch {ev.epoch} (step {ev.step})", cal, truth)
        if ev.step == cal.cfg.total_steps:
            shutil.copy(ckpt_dir / "checkpoint.pt", out / f"prepolish_{tag}.pt")

    run_stages(cal, RunControl(keep, checkpoint_dir=ckpt_dir), assessment=False)
    return cal


def redraw_reference(cal: SoacCalibrator, draw: int) -> None:
    """A fresh reference NeRF trained as the run trains it (as many patches a step, the
    same learning-rate decay and visibility rebuilds), its weights and jitter from torch
    seed ``draw``, in place of the run's."""
    ref = cal.reference
    cal.renderers[ref], cal.grids[ref] = train_reference_draw(
        # The patches of the polish's draw 0: only the torch seed differs between draws.
        DrawInputs.of(cal),
        draw,
        cal.cfg.seed + DRAW_PATCH_SEED_OFFSET,
    )


def report(label: str, cal: SoacCalibrator, truth: Calibration) -> None:
    estimate = cal.calib.estimate()
    errors = calibration_errors(estimate, truth, cal.reference)
    parts = []
    for sid, e in errors.items():
        if sid not in cal.cameras:
            continue
        d = [
            round(100 * (a - b), 1)
            for a, b in zip(estimate[sid].translation, truth[sid].translation, strict=True)
        ]
        parts.append(
            f"{sid} {e.rotation_deg:.3f}° / {e.translation_cm:.2f} cm {d} / {e.time_ms:.2f} ms"
        )
    print(f"{label}: " + "; ".join(parts), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--draws", default="1000", help="comma-separated torch seeds")
    ap.add_argument(
        "--from-truth", action="store_true", help="start at the ground truth, not the priors"
    )
    args = ap.parse_args()
    torch.set_num_threads(1)  # as soac bench --jobs 2 runs each seed
    args.out.mkdir(parents=True, exist_ok=True)
    clean, log = seed_log(args.out, args.seed, args.from_truth)
    _, truth = calibration_from("ground-truth", clean)
    tag = f"seed{args.seed}" + ("-truth" if args.from_truth else "")
    prepolish = args.out / f"prepolish_{tag}.pt"
    if not prepolish.is_file():
        run = train_keeping_prepolish(log, args.seed, args.out, truth, tag)
        report(f"{tag}, the run (polished against its own NeRF)", run, truth)
    state = torch.load(prepolish, map_location="cpu", weights_only=True)
    for draw in (int(d) for d in args.draws.split(",")):
        cal = calibrator(log, args.seed)
        cal.load_state(state)
        redraw_reference(cal, draw)
        register_all(cal)
        report(f"{tag}, reference NeRF drawn from {draw}", cal, truth)


if __name__ == "__main__":
    main()
