"""The package graph: `lint-imports` keeps pyproject.toml's layer contract, and would refuse an
import that goes up a layer."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINT_IMPORTS = str(Path(sys.executable).with_name("lint-imports"))


def _lint(root: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run(
        [LINT_IMPORTS, "--no-cache"], cwd=root, env=env, capture_output=True, text=True
    )


def test_the_packages_keep_their_layers() -> None:
    proc = _lint(ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "1 kept, 0 broken" in proc.stdout


def test_an_import_up_a_layer_is_refused(tmp_path: Path) -> None:
    for package in ("soac", "service", "worker"):
        shutil.copytree(
            ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__")
        )
    shutil.copy(ROOT / "pyproject.toml", tmp_path)
    se3 = tmp_path / "soac" / "geometry" / "se3.py"
    se3.write_text(se3.read_text() + "\nfrom soac.log import schema as _up  # noqa\n")
    proc = _lint(tmp_path)
    assert proc.returncode != 0
    assert "soac.geometry.se3 -> soac.log" in proc.stdout, proc.stdout
