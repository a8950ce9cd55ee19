"""The preset-or-config-file options the benchmark scripts share, and the config they give."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from soac.calib.config import PRESETS, CalibConfig, load_config_file, make_config


def add_config_args(parser: argparse.ArgumentParser, default_preset: str) -> None:
    """``--preset NAME`` or ``--config FILE`` (a JSON file of overrides on a preset)."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--preset", choices=tuple(PRESETS), default=default_preset)
    group.add_argument("--config", type=Path, help="JSON file of config overrides")


def config_from(args: argparse.Namespace, extra: dict[str, Any]) -> CalibConfig:
    """The config ``args`` name, with ``extra`` set on top."""
    if args.config is not None:
        return load_config_file(args.config, args.preset, extra)
    return make_config(args.preset, extra)
