"""Uploads: stored at once (202), then validated on the validation queue; a bad log ends
``invalid`` with every problem and keeps nothing but its record; a big one gets 413."""

from __future__ import annotations

import io
import json
import tarfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from soac.log import pack_directory, unpack_archive
from tests.service.conftest import UPLOAD_CAP, Service, post_log, wait_validated

pytestmark = pytest.mark.slow


def _stored(service: Service) -> tuple[set[str], list[Path]]:
    logs = {p.name for p in (service.data_dir / "drive-logs").iterdir()}
    staging = list((service.data_dir / "uploads").iterdir())
    return logs, staging


def _post(service: Service, body: bytes | Iterator[bytes], ctype: str = "application/gzip"):
    with service.client() as c:
        return c.post("/v1/drive-logs", content=body, headers={"Content-Type": ctype})


def _refused(service: Service, body: bytes, **headers: str) -> dict:
    """``body`` uploaded, validated and found ``invalid``: only its record is kept."""
    with service.client() as c:
        log = post_log(c, body, **headers)
    assert log["state"] == "invalid" and log["problems"], log
    assert log["summary"] is None and log["validated_at"]
    kept = {p.name for p in service.storage.drive_log_dir(log["id"]).iterdir()}
    assert kept <= {"record.json", "record.json.lock"}, kept
    assert list((service.data_dir / "uploads").iterdir()) == []
    return log


def test_invalid_log_lists_every_problem_and_keeps_nothing(
    service: Service, log_archive: Path, tmp_path: Path
) -> None:
    root = unpack_archive(log_archive, tmp_path / "log")
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["sensors"][1]["intrinsics"]["fx"] = -5.0
    manifest["sensors"][2]["width"] = 0
    (root / "manifest.json").write_text(json.dumps(manifest))
    (root / "sensors" / "cam_front_left" / "frames.csv").write_text("t_us,image\nabc,x.png\n")
    archive = pack_directory(root, tmp_path / "bad.tar.gz")
    log = _refused(service, archive.read_bytes())
    where = [p["where"] for p in log["problems"]]
    assert "sensors[1].intrinsics.fx" in where
    assert "sensors[2].width" in where
    assert any(w.startswith("sensors/cam_front_left/frames.csv") for w in where)
    # A job on it is refused with the same problems.
    with service.client() as c:
        resp = c.post("/v1/jobs", json={"drive_log_id": log["id"], "preset": "paper"})
    assert resp.status_code == 409, resp.text
    assert resp.headers["content-type"] == "application/problem+json"
    assert resp.json()["type"] == "/problems/invalid-drive-log"
    assert [p["where"] for p in resp.json()["problems"]] == where


@pytest.mark.parametrize(
    ("name", "body"),
    [
        ("junk", b"this is not an archive at all" * 10),
        ("truncated", None),
        ("escape", "escape"),
    ],
)
def test_unusable_archives_end_invalid(
    service: Service, log_archive: Path, name: str, body: bytes | str | None
) -> None:
    if body is None:
        body = log_archive.read_bytes()[:4000]
    elif body == "escape":
        buf = io.BytesIO()
        with tarfile.open(fileobj=buf, mode="w:gz") as tf:
            data = b"{}"
            info = tarfile.TarInfo("../../outside.json")
            info.size = len(data)
            tf.addfile(info, io.BytesIO(data))
        body = buf.getvalue()
    _refused(service, body)
    assert not (service.data_dir.parent / "outside.json").exists()


def test_an_empty_upload_is_422_at_once_and_stores_nothing(service: Service) -> None:
    before = _stored(service)
    resp = _post(service, b"")
    assert resp.status_code == 422, resp.text
    assert resp.json()["type"] == "/problems/invalid-drive-log"
    assert _stored(service) == (before[0], [])


def test_oversized_upload_is_413_with_or_without_content_length(service: Service) -> None:
    before = _stored(service)
    big = b"\x1f\x8b" + b"\0" * (UPLOAD_CAP + 10)
    resp = _post(service, big)
    assert resp.status_code == 413
    assert "upload limit" in resp.json()["detail"]

    def chunks() -> Iterator[bytes]:  # no Content-Length: counted while streaming
        for _ in range(UPLOAD_CAP // (1 << 20) + 2):
            yield b"\0" * (1 << 20)

    resp = _post(service, chunks())
    assert resp.status_code == 413
    assert _stored(service) == (before[0], [])


def test_bag_upload_is_converted_then_validated(service: Service, tmp_path: Path) -> None:
    pytest.importorskip("rosbags")
    from tests.convert.bag_fixture import write_bag

    bag = write_bag(tmp_path / "rec.bag", "ros1")
    params = {"source": "bag", "reference_camera": "/cam_front/image_raw",
              "camera": "/cam_left/image_raw/compressed", "lidar": "/lidar/points",
              "odometry": "/odom"}  # fmt: skip
    with service.client() as c:
        resp = c.post("/v1/drive-logs", params=params, content=bag.path.read_bytes(),
                      headers={"Content-Type": "application/x-rosbag"})  # fmt: skip
        assert resp.status_code == 202, resp.text
        got = wait_validated(c, resp.json()["id"])
        assert got["state"] == "ready", got
        assert [s["id"] for s in got["summary"]["sensors"]] == ["cam_front", "cam_left", "lidar"]

        # A ROS 2 bag folder travels as an archive.
        folder = write_bag(tmp_path / "ros2", "ros2").path
        archive = pack_directory(folder, tmp_path / "ros2.tar.gz")
        resp = c.post("/v1/drive-logs", params=params, content=archive.read_bytes(),
                      headers={"Content-Type": "application/gzip"})  # fmt: skip
        assert resp.status_code == 202, resp.text
        assert wait_validated(c, resp.json()["id"])["state"] == "ready"

        bad = c.post("/v1/drive-logs", params={**params, "odometry": "/nope"},
                     content=bag.path.read_bytes())  # fmt: skip
        assert bad.status_code == 202, bad.text
        refused = wait_validated(c, bad.json()["id"])
        assert refused["state"] == "invalid" and "/nope" in json.dumps(refused["problems"])
        assert c.post("/v1/drive-logs", params={"source": "bag"},
                      content=b"#ROSBAG V2.0").status_code == 422  # fmt: skip


def test_a_gzip_body_is_named_a_tar_gz_whatever_its_content_type() -> None:
    from service.uploads import _suffix

    gz = b"\x1f\x8b\x08\x00" + b"\x00" * 12
    assert _suffix("application/gzip", gz) == ".tar.gz"  # "gzip" ends in "zip"
    assert _suffix("application/zip", gz) == ".tar.gz"
    assert _suffix("application/zip", b"PK\x03\x04" + b"\x00" * 12) == ".zip"
    assert _suffix("application/x-tar", b"manifest.json\x00") == ".tar"


@pytest.mark.parametrize(
    "packer",
    [
        ("tar", "-czf", "{archive}", "."),  # writes a "./" entry
        ("zip", "-qr", "{archive}", "."),  # Info-ZIP: an entry per folder ("sensors/")
    ],
    ids=["tar-czf-C-dot", "zip-r-dot"],
)
def test_a_folder_packed_the_usual_way_uploads(
    service: Service, log_archive: Path, tmp_path: Path, packer: tuple[str, ...]
) -> None:
    """``tar -czf log.tar.gz -C LOGDIR .`` and ``cd LOGDIR && zip -r log.zip .`` are
    accepted as the tools write them."""
    import shutil
    import subprocess

    if shutil.which(packer[0]) is None:
        pytest.skip(f"{packer[0]} is not installed")
    root = unpack_archive(log_archive, tmp_path / "log")
    archive = tmp_path / ("dot.tar.gz" if packer[0] == "tar" else "dot.zip")
    subprocess.run([a.format(archive=archive) for a in packer], cwd=root, check=True)
    with service.client() as c:
        log = post_log(c, archive.read_bytes())
    assert log["state"] == "ready", log
    assert log["name"] == json.loads((root / "manifest.json").read_text())["name"]


def test_a_multipart_form_upload_is_accepted(service: Service, log_archive: Path) -> None:
    """``curl -F file=@log.tar.gz``: the way most clients and browsers send a file."""
    with service.client() as c:
        resp = c.post(
            "/v1/drive-logs",
            data={"note": "from a form"},  # another field beside the file is allowed
            files={"file": ("log.tar.gz", log_archive.read_bytes(), "application/octet-stream")},
        )
        assert resp.status_code == 202, resp.text
        log = wait_validated(c, resp.json()["id"])
    assert log["state"] == "ready" and log["vehicle_id"] == "synth-0002"
    # The stored log is the archive's, byte for byte.
    assert log["size_bytes"] == log_archive.stat().st_size


def _multipart(parts: list[tuple[str, bytes]], boundary: str = "b0undary") -> tuple[bytes, str]:
    body = b"".join(
        f'--{boundary}\r\nContent-Disposition: form-data; name="{name}"; filename="x"\r\n'
        f"Content-Type: application/octet-stream\r\n\r\n".encode()
        + data
        + b"\r\n"
        for name, data in parts
    )
    return body + f"--{boundary}--\r\n".encode(), f"multipart/form-data; boundary={boundary}"


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("no file part", "no part named 'file'"),
        ("two file parts", "more than one part named 'file'"),
        ("no boundary", "without a boundary"),
        ("cut short", "before its closing boundary"),
        ("huge other field", "exceed"),
        ("header bomb", "multipart"),
    ],
)
def test_bad_multipart_bodies_are_422_and_keep_nothing(
    service: Service, log_archive: Path, case: str, message: str
) -> None:
    data = log_archive.read_bytes()
    body, ctype = {
        "no file part": lambda: _multipart([("archive", b"a log was meant to be here")]),
        "two file parts": lambda: _multipart([("file", data), ("file", data)]),
        "no boundary": lambda: (_multipart([("file", data)])[0], "multipart/form-data"),
        "cut short": lambda: (_multipart([("file", data)])[0][:-40], _multipart([])[1]),
        "huge other field": lambda: _multipart([("note", b"x" * (1 << 20)), ("file", data)]),
        "header bomb": lambda: (
            b"--b0undary\r\nX-Junk: " + b"a" * (1 << 20) + b"\r\n\r\n" + data,
            "multipart/form-data; boundary=b0undary",
        ),
    }[case]()
    before = _stored(service)
    resp = _post(service, body, ctype)
    assert resp.status_code == 422, (case, resp.text)
    assert message in resp.json()["detail"], (case, resp.text)
    assert len(resp.content) < 4096
    assert _stored(service) == (before[0], [])


def test_an_oversized_multipart_file_is_413(service: Service) -> None:
    body, ctype = _multipart([("file", b"\x1f\x8b" + b"\0" * (UPLOAD_CAP + 10))])

    def chunks() -> Iterator[bytes]:  # streamed, so only the count while reading can stop it
        for i in range(0, len(body), 1 << 20):
            yield body[i : i + (1 << 20)]

    before = _stored(service)
    resp = _post(service, chunks(), ctype)
    assert resp.status_code == 413
    assert _stored(service) == (before[0], [])
