"""The ``soac`` commands end to end, as a user runs them."""

from __future__ import annotations

import json
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

from soac.cli.main import main
from soac.log import pack_directory
from tests.helpers import edit_manifest


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_validate_good_log_prints_summary(tiny_log: Path, capsys) -> None:
    code, out, _ = run(["validate", str(tiny_log)], capsys)
    assert code == 0
    assert "valid" in out
    for word in (
        "cam_front",
        "cam_left",
        "lidar_top",
        "duration",
        "coverage",
        "mean speed",
        "speed variation",
    ):
        assert word in out


def test_validate_lists_every_problem_and_fails(tiny_log: Path, capsys) -> None:
    def change(d):
        d["sensors"][0]["intrinsics"]["fx"] = 0
        d["sensors"][2]["prior"]["rotation"] = [2, 0, 0, 0]

    edit_manifest(tiny_log, change)
    frames = tiny_log / "sensors/cam_left/frames.csv"
    lines = frames.read_text().splitlines()
    lines[2] = lines[2].split(",")[0] + ",images/missing.png"
    frames.write_text("\n".join(lines) + "\n")
    code, out, _ = run(["validate", str(tiny_log)], capsys)
    assert code == 1
    assert "sensors[0].intrinsics.fx" in out
    assert "sensors[2].prior.rotation" in out
    assert "sensors/cam_left/frames.csv:3" in out
    assert "3 errors" in out


def test_a_line_longer_than_the_console_is_not_broken(tiny_log: Path, capsys) -> None:
    # Scripts grep the output: a log path past 80 columns once split "3 errors" in two.
    deep = tiny_log.parent / ("a-directory-name-long-enough-to-pass-eighty-columns-" * 2) / "log"
    deep.parent.mkdir(parents=True)
    tiny_log.rename(deep)
    edit_manifest(deep, lambda d: d["sensors"][0]["intrinsics"].update(fx=0))
    code, out, _ = run(["validate", str(deep)], capsys)
    assert code == 1
    assert f"{deep}: 1 error" in out.splitlines()


def test_validate_json(tiny_log: Path, capsys) -> None:
    code, out, _ = run(["validate", "--json", str(tiny_log)], capsys)
    assert code == 0
    doc = json.loads(out)
    assert doc["ok"] is True
    assert doc["summary"]["sensors"][0]["id"] == "cam_front"
    time = doc["observability"]["time"]
    assert set(time) == {"cam_left", "lidar_top"}
    assert all({"signature_mps", "observable", "threshold_mps"} <= set(v) for v in time.values())
    assert set(doc["observability"]["scene"]) == {"lidar_top"}


def test_validate_reports_a_straight_drive(tmp_path: Path, capsys) -> None:
    log = tmp_path / "straight"
    assert (
        run(
            ["synth", str(log), "--frames", "4", "--size", "32x20", "--motion", "straight"], capsys
        )[0]
        == 0
    )
    code, out, _ = run(["validate", str(log)], capsys)
    assert code == 0
    assert "time offset unobservable" in out and "looks like a translation" in out
    assert "median range" in out


def test_validate_archives(tiny_log: Path, tmp_path: Path, capsys) -> None:
    archive = pack_directory(tiny_log, tmp_path / "log.zip")
    assert run(["validate", str(archive)], capsys)[0] == 0
    evil = tmp_path / "evil.tar"
    with tarfile.open(evil, "w") as tf:
        info = tarfile.TarInfo("../../escape.txt")
        tf.addfile(info)
    code, _out, err = run(["validate", str(evil)], capsys)
    assert code == 1
    assert "escapes" in err
    assert not (tmp_path.parent / "escape.txt").exists()


def test_perturb_evaluate_preview(tiny_log: Path, tmp_path: Path, capsys) -> None:
    out_log = tmp_path / "perturbed"
    code, out, _ = run(
        [
            "perturb",
            str(tiny_log),
            "--rotation-deg",
            "5",
            "--translation-m",
            "0.5",
            "--time-ms",
            "100",
            "--seed",
            "3",
            "--out",
            str(out_log),
        ],
        capsys,
    )
    assert code == 0, out
    code, out, _ = run(["evaluate", "prior", str(out_log), "--json"], capsys)
    assert code == 0
    errors = json.loads(out)["errors"]
    assert errors["cam_left"]["time_ms"] == pytest.approx(100.0)
    assert errors["lidar_top"]["translation_cm"] == pytest.approx(86.6, abs=0.1)
    code, out, _ = run(["evaluate", "prior", str(out_log)], capsys)
    assert code == 0 and "prior vs ground truth" in out
    png = tmp_path / "prev.png"
    code, out, _ = run(
        [
            "preview",
            str(out_log),
            "--calibration",
            "ground-truth",
            "--sensor",
            "cam_left",
            "--frame",
            "1",
            str(png),
        ],
        capsys,
    )
    assert code == 0 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    code, _, err = run(["preview", str(out_log), "--sensor", "lidar_top", str(png)], capsys)
    assert code == 1 and "not a camera" in err


def test_perturb_in_place_and_archive_needs_out(tiny_log: Path, tmp_path: Path, capsys) -> None:
    assert run(["perturb", str(tiny_log), "--seed", "1"], capsys)[0] == 0
    code, out, _ = run(["evaluate", "prior", str(tiny_log), "--json"], capsys)
    assert json.loads(out)["errors"]["cam_left"]["time_ms"] == pytest.approx(100.0)
    archive = pack_directory(tiny_log, tmp_path / "a.tar.gz")
    code, _, err = run(["perturb", str(archive)], capsys)
    assert code == 1 and "--out" in err


def test_errors_are_reported_not_raised(tiny_log: Path, tmp_path: Path, capsys) -> None:
    edit_manifest(tiny_log, lambda d: d.pop("ground_truth"))
    code, _, err = run(["evaluate", "prior", str(tiny_log)], capsys)
    assert code == 1 and "no ground_truth" in err
    code, _, err = run(["perturb", str(tiny_log), "--out", str(tmp_path / "x")], capsys)
    assert code == 1 and "ground_truth.cam_left" in err
    code, _, err = run(["synth", str(tmp_path / "s"), "--size", "320by192"], capsys)
    assert code == 1 and "--size" in err
    code, _, err = run(["synth", str(tmp_path / "e"), "--exposure-spread", "1.5"], capsys)
    assert code == 1 and "--exposure-spread" in err and not (tmp_path / "e").exists()
    code, _, err = run(["validate", str(tmp_path / "nothing-here")], capsys)
    assert code == 1


def test_synth_then_validate(tmp_path: Path, capsys) -> None:
    out = tmp_path / "s"
    code, text, _ = run(
        [
            "synth",
            str(out),
            "--frames",
            "2",
            "--size",
            "48x32",
            "--no-lidar",
            "--motion",
            "straight",
            "--seed",
            "4",
        ],
        capsys,
    )
    assert code == 0 and "wrote" in text
    assert run(["validate", str(out)], capsys)[0] == 0


def test_console_script_entry_point(tiny_log: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "soac.cli.main", "validate", str(tiny_log)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr


def test_a_validation_worker_refuses_a_gpu(capsys) -> None:
    code, _, err = run(
        ["worker", "--validation", "--gpu", "0", "--redis-url", "redis://127.0.0.1:1/0"], capsys
    )
    assert code == 1 and "--validation runs on the CPU" in err
