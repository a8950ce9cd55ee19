"""``soac evaluate`` and ``soac preview``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rich.table import Table

from soac.calibration import CalibrationSourceError, calibration_from
from soac.cli.common import CommandError, console, open_log
from soac.evaluate import calibration_errors, errors_json


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="error of a result against the log's ground truth")
    p.add_argument("result", help="RESULT.json, or 'prior' to evaluate the log's priors")
    p.add_argument("log", type=Path)
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--out", type=Path, help="also write the JSON here")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("preview", help="LiDAR points over a camera image, before and after")
    p.add_argument("log", type=Path)
    p.add_argument("out", type=Path, help="PNG file to write")
    p.add_argument(
        "--calibration",
        default="ground-truth",
        help="'prior', 'ground-truth' or RESULT.json (the 'after' panel)",
    )
    p.add_argument(
        "--before",
        default="prior",
        help="the 'before' panel, same choices; 'none' for a single panel",
    )
    p.add_argument("--sensor", required=True, help="camera id")
    p.add_argument("--frame", type=int, help="frame index (default: the middle frame)")
    p.set_defaults(func=cmd_preview)


def cmd_evaluate(args: argparse.Namespace) -> int:
    log = open_log(args.log)
    try:
        try:
            label, estimate = calibration_from(args.result, log)
            _, truth = calibration_from("ground-truth", log)
        except CalibrationSourceError as exc:
            raise CommandError(str(exc)) from exc
        errors = calibration_errors(estimate, truth, log.reference)
    finally:
        log.close()
    doc = {
        "drive_log": log.name,
        "calibration": str(args.result),
        "method": label,
        "errors": errors_json(errors),
    }
    if args.out:
        args.out.write_text(json.dumps(doc, indent=2) + "\n")
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    table = Table(title=f"{label} vs ground truth on {log.name}")
    for col in ("sensor", "rotation (°)", "translation (cm)", "time (ms)"):
        table.add_column(col, justify="right" if col != "sensor" else "left")
    for sid, e in errors.items():
        table.add_row(sid, f"{e.rotation_deg:.3f}", f"{e.translation_cm:.2f}", f"{e.time_ms:.2f}")
    console.print(table)
    return 0


def cmd_preview(args: argparse.Namespace) -> int:
    from soac.preview import render_preview

    log = open_log(args.log)
    try:
        if args.sensor not in {c.id for c in log.manifest.cameras}:
            cams = ", ".join(c.id for c in log.manifest.cameras)
            raise CommandError(f"--sensor {args.sensor!r}: not a camera of this log ({cams})")
        try:
            panels = []
            if args.before != "none" and args.before != args.calibration:
                panels.append(calibration_from(args.before, log))
            panels.append(calibration_from(args.calibration, log))
            render_preview(log, args.sensor, panels, args.frame, args.out)
        except (CalibrationSourceError, ValueError) as exc:
            raise CommandError(str(exc)) from exc
    finally:
        log.close()
    console.print(f"wrote {args.out}")
    return 0
