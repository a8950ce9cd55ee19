"""``soac synth``, ``soac validate`` and ``soac perturb``."""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict
from pathlib import Path

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from soac.cli.common import CommandError, console, open_log, parse_size
from soac.log import DriveLog, check_log, copy_log, write_manifest
from soac.log.archive import ArchiveError, is_archive
from soac.log.observability import scene_structure, time_observability
from soac.log.validate import DEFAULT_TIME_BOUND_S
from soac.perturb import PerturbError, perturb_manifest
from soac.summary import summarize
from soac.synth import SynthConfig, generate


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("synth", help="write a synthetic drive log with ground truth")
    p.add_argument("out", type=Path)
    p.add_argument("--cameras", type=int, choices=(1, 2, 3, 4, 5), default=3)
    p.add_argument("--lidar", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--size", default="320x192", help="WIDTHxHEIGHT")
    p.add_argument("--motion", choices=("curve", "straight"), default="curve")
    p.add_argument("--dynamic", action="store_true", help="moving cars, with masks")
    p.add_argument(
        "--no-masks", action="store_true", help="with --dynamic: write no masks (unfiltered)"
    )
    p.add_argument(
        "--exposure-spread",
        type=float,
        default=0.0,
        help="each camera but the reference at a gain in [1-S, 1+S] (default 0)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("validate", help="check a drive log against the spec")
    p.add_argument("log", type=Path)
    p.add_argument(
        "--time-bound-ms",
        type=float,
        default=DEFAULT_TIME_BOUND_S * 1e3,
        help="the job's bound on time-offset corrections (coverage check)",
    )
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("perturb", help="priors = ground truth + the paper's fixed errors")
    p.add_argument("log", type=Path)
    p.add_argument("--rotation-deg", type=float, default=5.0)
    p.add_argument("--translation-m", type=float, default=0.5)
    p.add_argument("--time-ms", type=float, default=100.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, help="write a copy here (default: rewrite in place)")
    p.set_defaults(func=cmd_perturb)


def cmd_synth(args: argparse.Namespace) -> int:
    w, h = parse_size(args.size)
    if args.frames < 2:
        raise CommandError("--frames must be at least 2")
    if not 0.0 <= args.exposure_spread < 1.0:
        raise CommandError("--exposure-spread must be in [0, 1)")
    cfg = SynthConfig(
        cameras=args.cameras,
        lidar=args.lidar,
        frames=args.frames,
        width=w,
        height=h,
        motion=args.motion,
        dynamic=args.dynamic,
        masks=not args.no_masks,
        seed=args.seed,
        exposure_spread=args.exposure_spread,
    )
    start = time.perf_counter()
    try:
        with Progress(
            TextColumn("[bold]synth[/] {task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=console,
            transient=True,
        ) as bar:
            task = bar.add_task("rendering", total=None)

            def progress(sensor: str, done: int, total: int) -> None:
                bar.update(task, completed=done, total=total, description=sensor)

            generate(args.out, cfg, progress)
    except (FileExistsError, ValueError) as exc:
        raise CommandError(str(exc)) from exc
    console.print(
        f"wrote {args.out} ({cfg.cameras} cameras{' + LiDAR' if cfg.lidar else ''}, "
        f"{cfg.frames} frames at {w}x{h}, {cfg.motion}) in "
        f"{time.perf_counter() - start:.1f} s"
    )
    return 0


def _print_summary(log: DriveLog) -> None:
    s = summarize(log)
    table = Table(
        title=f"drive log {s.name}" + (f" (vehicle {s.vehicle_id})" if s.vehicle_id else "")
    )
    for col in ("sensor", "type", "frames", "dropped", "rate", "detail"):
        table.add_column(col)
    for ss in s.sensors:
        ref = " (reference)" if ss.id == s.reference else ""
        table.add_row(
            ss.id + ref, ss.type, str(ss.frames), str(ss.dropped), f"{ss.rate_hz:.1f} Hz", ss.detail
        )
    console.print(table)
    console.print(
        f"duration {s.duration_s:.2f} s · trajectory {s.trajectory_poses} poses over "
        f"{s.trajectory_span_s:.2f} s · coverage {100 * s.coverage:.1f}% of frames · "
        f"distance {s.distance_m:.1f} m · mean speed {s.mean_speed_mps:.2f} m/s · "
        f"speed variation {100 * s.speed_variation:.1f}% · heading change "
        f"{s.heading_change_deg:.1f}° · ground truth {'yes' if s.has_ground_truth else 'no'}"
    )


def observability_json(log: DriveLog) -> dict[str, object]:
    """What the drive can pin down: per-sensor time observability, per-LiDAR structure."""
    return {
        "time": {sid: asdict(o) for sid, o in time_observability(log).items()},
        "scene": {lid: asdict(s) for lid, s in scene_structure(log).items()},
    }


def _print_observability(log: DriveLog) -> None:
    for sid, o in time_observability(log).items():
        style = "green" if o.observable else "yellow"
        console.print(f"[{style}]{sid}[/]: {o.describe()}", soft_wrap=True)
    for lid, s in scene_structure(log).items():
        style = "yellow" if s.open_scene else "green"
        console.print(f"[{style}]{lid}[/]: {s.describe()}", soft_wrap=True)


def cmd_validate(args: argparse.Namespace) -> int:
    try:
        report = check_log(args.log, time_bound_s=args.time_bound_ms * 1e-3, decode=True)
    except ArchiveError as exc:
        if args.json:
            print(
                json.dumps(
                    {
                        "ok": False,
                        "problems": [
                            {"where": str(args.log), "message": str(exc), "severity": "error"}
                        ],
                    }
                )
            )
            return 1
        raise CommandError(str(exc)) from exc
    try:
        if args.json:
            out = {"ok": report.ok, "problems": [p.as_dict() for p in report.problems]}
            if report.log is not None:
                out["summary"] = asdict(summarize(report.log))
                out["observability"] = observability_json(report.log)
            print(json.dumps(out, indent=2))
            return 0 if report.ok else 1
        for p in report.problems:
            style = "red" if p.severity == "error" else "yellow"
            console.print(f"[{style}]{p.severity}[/]: {p.where}: {p.message}", markup=True)
        if not report.ok:
            n = len(report.errors)
            console.print(f"[red]{args.log}: {n} error{'' if n == 1 else 's'}[/]")
            return 1
        _print_summary(report.log)
        _print_observability(report.log)
        console.print(f"[green]{args.log}: valid[/] ({len(report.warnings)} warnings)")
        return 0
    finally:
        if report.log is not None:
            report.log.close()


def cmd_perturb(args: argparse.Namespace) -> int:
    # A copy keeps every frame: the offset bound's drops are a calibration's to make.
    log = open_log(args.log, time_bound_s=0.0)
    try:
        manifest = perturb_manifest(
            log.manifest, args.rotation_deg, args.translation_m, args.time_ms, args.seed
        )
    except PerturbError as exc:
        raise CommandError(f"{args.log}: {exc}") from exc
    try:
        if args.out is not None:
            try:
                copy_log(log, args.out, manifest)
            except FileExistsError as exc:
                raise CommandError(str(exc)) from exc
            target = args.out
        else:
            if is_archive(Path(args.log)):
                raise CommandError(f"{args.log}: an archive is not rewritten in place; use --out")
            write_manifest(log.root, manifest)
            target = args.log
    finally:
        log.close()
    console.print(
        f"perturbed priors (±{args.rotation_deg}° per axis, ±{args.translation_m} m "
        f"per axis, ±{args.time_ms} ms, seed {args.seed}) written to {target}"
    )
    return 0
