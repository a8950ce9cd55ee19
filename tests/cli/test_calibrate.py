"""``soac calibrate`` and ``soac bench --throughput-only`` as a user runs them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from soac.cli.main import main
from soac.synth import SynthConfig, generate
from tests.calib.conftest import TINY_OVERRIDES

TINY = {"preset": "cpu", **TINY_OVERRIDES, "device": "cpu"}


@pytest.fixture(scope="module")
def log_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = SynthConfig(cameras=3, frames=3, width=48, height=32, supersample=1, seed=4)
    return generate(tmp_path_factory.mktemp("cli") / "log", cfg).root


def test_calibrate_writes_a_result(log_dir: Path, tmp_path: Path, capsys) -> None:
    config = tmp_path / "tiny.json"
    config.write_text(json.dumps(TINY))
    out = tmp_path / "result.json"
    ckpt = tmp_path / "ckpt"
    code = main(
        [
            "calibrate",
            str(log_dir),
            "--config",
            str(config),
            "--method",
            "moisst",
            "--out",
            str(out),
            "--checkpoint-dir",
            str(ckpt),
        ]
    )
    text = capsys.readouterr().out
    assert code == 0, text
    doc = json.loads(out.read_text())
    assert doc["format"] == "soac.calibration-result" and doc["method"] == "moisst"
    assert set(doc["sensors"]) == {"cam_front", "cam_front_left", "cam_front_right", "lidar_top"}
    assert "error vs ground truth" in text
    # MOISST results are judged the same way, and the command line says so.
    assert f"verdict: {doc['verdict']}" in text
    assert f"lidar_top: {doc['sensors']['lidar_top']['quality']['verdict']} (σ" in text
    assert (ckpt / "checkpoint.pt").is_file()
    assert main(["evaluate", str(out), str(log_dir), "--json"]) == 0


def test_calibrate_argument_errors(log_dir: Path, tmp_path: Path, capsys) -> None:
    assert main(["calibrate", str(log_dir), "--resume"]) == 1
    assert "--checkpoint-dir" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"epochs": -1}))
    assert main(["calibrate", str(log_dir), "--config", str(bad)]) == 1
    assert "epochs" in capsys.readouterr().err
    assert main(["calibrate", str(log_dir), "--config", str(tmp_path / "missing.json")]) == 1
    assert "missing.json" in capsys.readouterr().err


def test_a_cuda_device_without_cuda_is_refused(log_dir: Path, tmp_path: Path, capsys) -> None:
    """A valid config, so that only the device can end the run; on a machine with CUDA the
    device index is past any it has."""
    import torch

    config = tmp_path / "tiny.json"
    config.write_text(json.dumps(TINY))
    out = tmp_path / "result.json"
    device = f"cuda:{torch.cuda.device_count() + 7}"
    code = main(
        ["calibrate", str(log_dir), "--config", str(config), "--device", device, "--out", str(out)]
    )
    err = capsys.readouterr().err
    assert code == 1
    assert device in err or "CUDA" in err, err
    assert not out.exists()


def test_throughput_bench(tmp_path: Path, capsys, monkeypatch) -> None:
    import soac.bench.throughput as tp

    real = tp.measure
    monkeypatch.setattr(tp, "measure", lambda *a, **k: real(*a[:3], rays=64, steps=2))
    assert main(["bench", "--throughput-only", "--out", str(tmp_path), "--device", "cpu"]) == 0
    rows = json.loads((tmp_path / "throughput.json").read_text())
    assert [r["encoding"].split()[0] for r in rows] == ["tri-plane", "hash"]
    assert all(r["rays_per_s"] > 0 for r in rows)
    assert (tmp_path / "throughput.png").read_bytes()[:4] == b"\x89PNG"


def test_a_log_with_nothing_to_calibrate_is_refused_with_its_reason(tmp_path: Path, capsys) -> None:
    cfg = SynthConfig(cameras=1, lidar=False, frames=3, width=48, height=32, supersample=1)
    log = generate(tmp_path / "one-camera", cfg).root
    config = tmp_path / "tiny.json"
    config.write_text(json.dumps(TINY))
    code = main(["calibrate", str(log), "--config", str(config), "--out", str(tmp_path / "r")])
    assert code == 1
    assert "only its reference camera" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_device_auto_takes_cuda_where_there_is_one_else_the_cpu(
    log_dir: Path, tmp_path: Path
) -> None:
    import torch

    config = tmp_path / "tiny.json"
    config.write_text(json.dumps({**TINY, "quality": False}))
    out = tmp_path / "result.json"
    args = ["calibrate", str(log_dir), "--config", str(config), "--device", "auto"]
    assert main([*args, "--out", str(out)]) == 0
    device = json.loads(out.read_text())["device"]
    if torch.cuda.is_available():
        assert device.startswith("cuda"), device
    else:
        assert device == "cpu"
