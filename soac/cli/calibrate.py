"""``soac calibrate``: run SOAC or MOISST on a drive log, with a progress bar."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from soac.calib.config import PRESETS, ConfigError, load_config_file, make_config
from soac.calib.progress import CalibrationStopped, ProgressEvent
from soac.calibration import calibration_from
from soac.cli.common import CommandError, console, open_log, print_verdicts
from soac.evaluate import calibration_errors
from soac.log.drivelog import UnusableLogError


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="calibrate every sensor of a drive log")
    p.add_argument("log", type=Path)
    p.add_argument(
        "--method", choices=("soac", "moisst"), default=None, help="default: the config's (soac)"
    )
    group = p.add_mutually_exclusive_group()
    group.add_argument("--preset", choices=tuple(PRESETS), default="cpu")
    group.add_argument("--config", type=Path, help="JSON file of config overrides")
    p.add_argument("--device", default=None, help="auto, cpu, cuda or cuda:N")
    p.add_argument("--out", type=Path, default=Path("result.json"))
    p.add_argument("--checkpoint-dir", type=Path)
    p.add_argument("--resume", action="store_true", help="continue from --checkpoint-dir")
    p.set_defaults(func=cmd_calibrate)


def cmd_calibrate(args: argparse.Namespace) -> int:
    from soac.pipeline import calibrate

    if args.resume and args.checkpoint_dir is None:
        raise CommandError("--resume needs --checkpoint-dir")
    try:
        overrides = {k: v for k, v in (("method", args.method), ("device", args.device)) if v}
        # Through make_config, so that --method moisst gets MOISST's settings.
        config = (
            load_config_file(args.config, args.preset, overrides)
            if args.config is not None
            else make_config(args.preset, overrides)
        )
    except ConfigError as exc:
        raise CommandError(str(exc)) from exc
    log = open_log(args.log, time_bound_s=0.0)
    try:
        with Progress(
            TextColumn("[bold]{task.fields[method]}[/] epoch {task.fields[epoch]}"),
            BarColumn(),
            TextColumn("{task.percentage:>5.1f}%"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            TextColumn("{task.fields[loss]}"),
            console=console,
        ) as bar:
            task = bar.add_task(
                "calibrate",
                total=config.total_steps,
                method=config.method,
                epoch=f"0/{config.epochs}",
                loss="",
            )

            def progress(e: ProgressEvent) -> None:
                shown = {k: v for k, v in e.losses.items() if k.startswith(("nerf/", "reg/"))}
                loss = " ".join(f"{k.split('/')[-1]}={v:.4f}" for k, v in list(shown.items())[:3])
                bar.update(task, completed=e.step, epoch=f"{e.epoch}/{e.epochs}", loss=loss)

            try:
                result = calibrate(
                    log,
                    config,
                    progress=progress,
                    checkpoint_dir=args.checkpoint_dir,
                    resume=args.resume,
                )
            except CalibrationStopped as exc:
                raise CommandError(str(exc)) from exc
            except (RuntimeError, UnusableLogError) as exc:
                raise CommandError(str(exc)) from exc
        args.out.write_text(json.dumps(result.model_dump(mode="json"), indent=2) + "\n")
        gt_errors = {}
        if log.ground_truth() is not None:
            _, gt = calibration_from("ground-truth", log)
            est = {sid: r.pose() for sid, r in result.sensors.items()}
            gt_errors = calibration_errors(est, gt, log.reference)
    finally:
        log.close()
    table = Table(
        title=f"{result.method} on {result.drive_log} ({result.runtime_s:.0f} s, {result.device})"
    )
    # Translation and rotation are in the result file; the table fits 80 columns.
    cols = ["sensor", "δ (ms)", "moved from prior"]
    if gt_errors:
        cols.append("error vs ground truth")
    for c in cols:
        table.add_column(c, no_wrap=True)
    for sid, r in result.sensors.items():
        ch = r.change_from_prior
        row = [
            sid,
            f"{r.time_offset_s * 1e3:+.1f}",
            f"{ch.rotation_deg:.2f}° {ch.translation_m * 100:.1f}cm {ch.time_offset_ms:.1f}ms",
        ]
        if gt_errors:
            e = gt_errors.get(sid)
            row.append(
                "reference"
                if e is None
                else f"{e.rotation_deg:.3f}° {e.translation_cm:.2f}cm {e.time_ms:.2f}ms"
            )
        table.add_row(*row)
    console.print(table)
    print_verdicts(result.model_dump(mode="json"))
    console.print(f"wrote {args.out}")
    return 0
