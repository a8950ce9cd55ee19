"""``soac bench``: the paper's protocol over seeds, and the field throughput comparison."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from soac.calib.config import PRESETS, ConfigError, make_config, read_overrides_file
from soac.cli.common import CommandError, console, parse_size


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="SOAC vs MOISST over seeds; field throughput")
    p.add_argument("--out", type=Path, default=Path("bench-output"))
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument(
        "--first-seed",
        type=int,
        default=0,
        help="seeds FIRST to FIRST+SEEDS-1 (default 0); with --trust, the good "
        "scenario's FIRST to FIRST+GOOD_SEEDS-1 too",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="runs at once, each in its own process with cores/JOBS threads (default 1)",
    )
    p.add_argument("--methods", default="soac,moisst")
    p.add_argument("--preset", choices=tuple(PRESETS), default="cpu")
    p.add_argument("--cameras", type=int, choices=(3, 5), default=3)
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--size", default="320x192")
    p.add_argument("--motion", choices=("curve", "straight"), default="curve")
    p.add_argument("--device", default="auto")
    p.add_argument(
        "--config",
        type=Path,
        help="JSON file of config overrides on top of --preset, for every method and run",
    )
    p.add_argument(
        "--trust",
        action="store_true",
        help="verdict against actual error over good and failure-mode scenarios",
    )
    p.add_argument(
        "--suite",
        action="store_true",
        help="the fixed scenario suite (synthetic streets and the real KITTI-360 sample)",
    )
    p.add_argument(
        "--kitti360",
        type=Path,
        help="with --suite: the KITTI-360 sample folder (the real scenario is left out without it)",
    )
    p.add_argument(
        "--scenarios", help="with --trust or --suite: comma-separated subset of scenarios"
    )
    p.add_argument(
        "--good-seeds",
        type=int,
        help="with --trust: seeds of the good scenario (default --seeds), so that runs "
        "within 0.3°/3 cm/3 ms are there to count",
    )
    p.add_argument(
        "--reassess",
        action="store_true",
        help="with --trust: recompute quality from the kept final checkpoints, no retraining",
    )
    p.add_argument(
        "--throughput-only",
        action="store_true",
        help="only the side-by-side field throughput measurement",
    )
    p.set_defaults(func=cmd_bench)


def read_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The ``--config`` overrides, checked against the preset before any run starts."""
    if args.config is None:
        return {}
    try:
        data = read_overrides_file(args.config)
    except ConfigError as exc:
        raise CommandError(f"--config {exc}") from exc
    try:
        make_config(args.preset, data)
    except ConfigError as exc:
        raise CommandError(f"--config {args.config}: {exc}") from exc
    return data


def cmd_trust(args: argparse.Namespace, overrides: dict[str, Any]) -> int:
    from soac.bench.trust import run_trust, scenarios
    from soac.synth import SynthConfig

    w, h = parse_size(args.size)
    base = SynthConfig(cameras=args.cameras, frames=args.frames, width=w, height=h)
    known = [s.name for s in scenarios(base)]
    unknown = [n for n in (args.scenarios or "").split(",") if n and n not in known]
    if unknown:
        raise CommandError(
            f"--scenarios: unknown {', '.join(unknown)}; choose from {', '.join(known)}"
        )
    summary = run_trust(
        base,
        args.seeds,
        args.out,
        preset=args.preset,
        device=args.device,
        only=args.scenarios.split(",") if args.scenarios else None,
        reassess=args.reassess,
        overrides=overrides,
        log_line=console.print,
        jobs=args.jobs,
        good_seeds=args.good_seeds,
        first_seed=args.first_seed,
    )
    console.print((args.out / "trust.md").read_text())
    console.print(f"wrote {args.out}/trust.md and trust.json")
    return 0 if summary["runs"] else 1


def cmd_suite(args: argparse.Namespace, overrides: dict[str, Any]) -> int:
    from soac.bench.suite import Kitti360Source, run_suite, suite_scenarios
    from soac.synth import SynthConfig

    w, h = parse_size(args.size)
    base = SynthConfig(cameras=args.cameras, frames=args.frames, width=w, height=h)
    only = [n for n in (args.scenarios or "").split(",") if n]
    known = [s.name for s in suite_scenarios(base)]
    unknown = [n for n in only if n not in known]
    if unknown:
        raise CommandError(
            f"--scenarios: unknown {', '.join(unknown)}; choose from {', '.join(known)}"
        )
    if args.kitti360 is not None and not args.kitti360.is_dir():
        raise CommandError(f"--kitti360 {args.kitti360}: not a folder")
    summary = run_suite(
        base,
        args.out,
        seeds=args.seeds,
        preset=args.preset,
        device=args.device,
        overrides=overrides,
        kitti=None if args.kitti360 is None else Kitti360Source(args.kitti360),
        only=only or None,
        jobs=args.jobs,
        log_line=console.print,
    )
    console.print((args.out / "suite.md").read_text())
    console.print(f"wrote {args.out}/suite.md and suite.json")
    return 0 if summary["runs"] else 1


def cmd_bench(args: argparse.Namespace) -> int:
    import torch

    overrides = read_overrides(args)
    if args.seeds < 1 or args.first_seed < 0 or args.jobs < 1:
        raise CommandError("--seeds and --jobs must be at least 1, --first-seed at least 0")
    if args.suite and args.trust:
        raise CommandError("--suite and --trust are separate benches: choose one")
    if args.kitti360 is not None and not args.suite:
        raise CommandError("--kitti360 is for the suite (--suite)")
    if args.suite:
        if args.first_seed:
            raise CommandError("--first-seed is not for the suite: its seeds are per scenario")
        args.out.mkdir(parents=True, exist_ok=True)
        return cmd_suite(args, overrides)
    if args.good_seeds is not None and not args.trust:
        raise CommandError("--good-seeds is for the trust bench (--trust)")
    if args.trust:
        if args.good_seeds is not None and args.good_seeds < 1:
            raise CommandError("--good-seeds must be at least 1")
        args.out.mkdir(parents=True, exist_ok=True)
        return cmd_trust(args, overrides)
    from soac.bench.plots import throughput_plot
    from soac.bench.throughput import as_json, compare
    from soac.calib.trainer import resolve_device

    args.out.mkdir(parents=True, exist_ok=True)
    device = resolve_device(args.device)
    results = compare(device)
    (args.out / "throughput.json").write_text(json.dumps(as_json(results), indent=2))
    throughput_plot(results, args.out / "throughput.png")
    for r in results:
        console.print(
            f"{r.encoding}: {r.rays_per_s:,.0f} rays/s ({r.ms_per_step:.1f} ms per "
            f"{r.rays_per_step}-ray step, {r.parameters:,} field parameters, "
            f"{r.device}, {torch.get_num_threads()} threads)"
        )
    console.print(f"tri-plane / hash grid: {results[0].rays_per_s / results[1].rays_per_s:.1f}x")
    if args.throughput_only:
        return 0
    from soac.bench.protocol import BenchSpec, run_protocol
    from soac.synth import SynthConfig

    w, h = parse_size(args.size)
    spec = BenchSpec(
        seeds=args.seeds,
        first_seed=args.first_seed,
        jobs=args.jobs,
        methods=tuple(args.methods.split(",")),
        preset=args.preset,
        device=args.device,
        overrides=overrides,
        synth=SynthConfig(
            cameras=args.cameras, frames=args.frames, width=w, height=h, motion=args.motion
        ),
    )
    summary = run_protocol(spec, args.out, console.print)
    console.print((args.out / "summary.md").read_text())
    console.print(f"wrote {args.out}/summary.md, summary.json, boxplots.png, throughput.png")
    return 0 if summary else 1
