"""Entry point of the ``soac`` command."""

from __future__ import annotations

import argparse
import sys

from soac import __version__
from soac.cli import bench, calibrate, convert, data, evaluation, service
from soac.cli.common import CommandError, err_console


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="soac", description="SOAC spatio-temporal multi-sensor calibration"
    )
    parser.add_argument("--version", action="version", version=f"soac {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    data.add_parsers(sub)
    evaluation.add_parsers(sub)
    calibrate.add_parsers(sub)
    bench.add_parsers(sub)
    convert.add_parsers(sub)
    service.add_parsers(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except CommandError as exc:
        err_console.print(f"soac {args.command}: {exc}", markup=False, soft_wrap=True)
        return exc.code


if __name__ == "__main__":
    sys.exit(main())
