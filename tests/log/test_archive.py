"""Archives are unpacked safely: no escape, no links or devices, bombs refused."""

from __future__ import annotations

import io
import shutil
import stat
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

from soac.log import ArchiveError, ArchiveLimits, pack_directory, read_log, unpack_archive


def _tar(path: Path, members: list[tuple[tarfile.TarInfo, bytes | None]], mode: str = "w") -> Path:
    with tarfile.open(path, mode) as tf:
        for info, data in members:
            if data is not None:
                info.size = len(data)
                tf.addfile(info, io.BytesIO(data))
            else:
                tf.addfile(info)
    return path


def _info(name: str, kind: bytes = tarfile.REGTYPE, link: str = "") -> tarfile.TarInfo:
    info = tarfile.TarInfo(name)
    info.type = kind
    info.linkname = link
    return info


@pytest.mark.parametrize("suffix", [".tar", ".tar.gz", ".tgz", ".zip"])
def test_round_trip_through_each_archive_kind(tiny_log: Path, tmp_path: Path, suffix: str) -> None:
    archive = pack_directory(tiny_log, tmp_path / f"log{suffix}")
    log = read_log(archive)
    try:
        assert log.name == "tiny-log"
        assert log.load_image("cam_left", 1).shape == (24, 32, 3)
        unpacked = log.root
        assert unpacked.is_dir()
    finally:
        log.close()
    assert not unpacked.exists()


def test_manifest_inside_single_top_level_folder(tiny_log: Path, tmp_path: Path) -> None:
    archive = tmp_path / "nested.tar.gz"
    with tarfile.open(archive, "w:gz") as tf:
        tf.add(tiny_log, arcname="urban-loop-0007")
    root = unpack_archive(archive, tmp_path / "out")
    assert root.name == "urban-loop-0007"
    assert (root / "manifest.json").is_file()


def test_manifest_two_levels_down_is_refused(tiny_log: Path, tmp_path: Path) -> None:
    archive = tmp_path / "deep.tar"
    with tarfile.open(archive, "w") as tf:
        tf.add(tiny_log, arcname="a/b")
    with pytest.raises(ArchiveError, match=r"manifest\.json is neither"):
        unpack_archive(archive, tmp_path / "out")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("member", "text"),
    [
        ((_info("../evil.txt"), b"x"), "escapes"),
        ((_info("a/../../evil.txt"), b"x"), "escapes"),
        ((_info("/etc/evil.txt"), b"x"), "absolute"),
        ((_info("link", tarfile.SYMTYPE, "/etc/passwd"), None), "is a link"),
        ((_info("hard", tarfile.LNKTYPE, "manifest.json"), None), "is a link"),
        ((_info("dev", tarfile.CHRTYPE), None), "not a regular file"),
        ((_info("blk", tarfile.BLKTYPE), None), "not a regular file"),
        ((_info("fifo", tarfile.FIFOTYPE), None), "not a regular file"),
    ],
)
def test_hostile_tar_members(
    tmp_path: Path, member: tuple[tarfile.TarInfo, bytes | None], text: str
) -> None:
    archive = _tar(tmp_path / "bad.tar", [(_info("manifest.json"), b"{}"), member])
    with pytest.raises(ArchiveError, match=text):
        unpack_archive(archive, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    assert not (tmp_path / "evil.txt").exists()


def test_hostile_zip_members(tmp_path: Path) -> None:
    for name, text in [
        ("../evil.txt", "escapes"),
        ("/abs.txt", "absolute"),
        ("C:/win.txt", "absolute"),
    ]:
        archive = tmp_path / "bad.zip"
        with zipfile.ZipFile(archive, "w") as zf:
            zf.writestr("manifest.json", "{}")
            zf.writestr(zipfile.ZipInfo(name), b"x")
        with pytest.raises(ArchiveError, match=text):
            unpack_archive(archive, tmp_path / "out")
        assert not (tmp_path / "out").exists()


def test_zip_symlink_is_refused(tmp_path: Path) -> None:
    archive = tmp_path / "link.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        info = zipfile.ZipInfo("link")
        info.external_attr = (stat.S_IFLNK | 0o777) << 16
        zf.writestr(info, "/etc/passwd")
    with pytest.raises(ArchiveError, match="is a link"):
        unpack_archive(archive, tmp_path / "out")


def test_zip_bomb_is_refused_by_bytes_written(tmp_path: Path) -> None:
    archive = tmp_path / "bomb.zip"
    with zipfile.ZipFile(archive, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("manifest.json", "{}")
        zf.writestr("sensors/a/blob.bin", b"\0" * (8 << 20))
    assert archive.stat().st_size < 64 << 10
    limits = ArchiveLimits(max_total_bytes=4 << 20, max_members=100, max_file_bytes=16 << 20)
    with pytest.raises(ArchiveError, match="more than 4194304 bytes in all"):
        unpack_archive(archive, tmp_path / "out", limits)
    limits = ArchiveLimits(max_total_bytes=64 << 20, max_members=100, max_file_bytes=1 << 20)
    with pytest.raises(ArchiveError, match="over the 1048576-byte cap"):
        unpack_archive(archive, tmp_path / "out", limits)
    assert not (tmp_path / "out").exists()


def test_tar_bomb_is_refused_while_streaming(tmp_path: Path) -> None:
    archive = _tar(
        tmp_path / "bomb.tar.gz",
        [(_info("manifest.json"), b"{}"), (_info("big.bin"), b"\0" * (8 << 20))],
        "w:gz",
    )
    limits = ArchiveLimits(max_total_bytes=1 << 30, max_members=100, max_file_bytes=1 << 20)
    with pytest.raises(ArchiveError, match=r"big\.bin"):
        unpack_archive(archive, tmp_path / "out", limits)


def test_member_count_cap(tmp_path: Path) -> None:
    members = [(_info(f"f{i}"), b"") for i in range(50)]
    archive = _tar(tmp_path / "many.tar", members)
    with pytest.raises(ArchiveError, match="more than 10 members"):
        unpack_archive(archive, tmp_path / "out", ArchiveLimits(max_members=10))


def test_duplicate_member_is_refused(tmp_path: Path) -> None:
    archive = _tar(
        tmp_path / "dup.tar", [(_info("manifest.json"), b"{}"), (_info("manifest.json"), b"{}")]
    )
    with pytest.raises(ArchiveError, match="appears twice"):
        unpack_archive(archive, tmp_path / "out")


def test_truncated_and_mislabelled_archives(tiny_log: Path, tmp_path: Path) -> None:
    good = pack_directory(tiny_log, tmp_path / "log.tar.gz")
    cut = tmp_path / "cut.tar.gz"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ArchiveError, match=r"truncated or corrupt|not a readable"):
        unpack_archive(cut, tmp_path / "out1")
    assert not (tmp_path / "out1").exists()
    fake = tmp_path / "fake.zip"
    fake.write_bytes(b"this is not an archive at all" * 10)
    with pytest.raises(ArchiveError, match="not a readable"):
        unpack_archive(fake, tmp_path / "out2")
    zipped = pack_directory(tiny_log, tmp_path / "log.zip")
    cutzip = tmp_path / "cut.zip"
    cutzip.write_bytes(zipped.read_bytes()[:-200])
    with pytest.raises(ArchiveError):
        unpack_archive(cutzip, tmp_path / "out3")


def test_target_must_be_empty(tiny_log: Path, tmp_path: Path) -> None:
    archive = pack_directory(tiny_log, tmp_path / "log.tar")
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(ArchiveError, match="not empty"):
        unpack_archive(archive, out)
    assert (out / "keep.txt").read_text() == "mine"


def test_an_archive_of_the_folder_itself_unpacks(tiny_log: Path, tmp_path: Path) -> None:
    """``tar -czf log.tar.gz -C LOGDIR .``, the usual way to pack a folder, writes ``./`` and
    ``./manifest.json``: the root entry is the folder itself, not a member without a path."""
    archive = tmp_path / "log.tar.gz"
    subprocess.run(["tar", "-czf", str(archive), "-C", str(tiny_log), "."], check=True)
    with tarfile.open(archive) as tf:
        assert tf.getnames()[0] in (".", "./")
    root = unpack_archive(archive, tmp_path / "out")
    assert root == tmp_path / "out"
    assert read_log(root).frames == read_log(tiny_log).frames
    # The same from Python's zipfile, with a "./" folder entry.
    zipped = tmp_path / "log.zip"
    with zipfile.ZipFile(zipped, "w") as zf:
        zf.writestr("./", b"")
        for path in sorted(tiny_log.rglob("*")):
            if path.is_file():
                zf.write(path, "./" + path.relative_to(tiny_log).as_posix())
    assert unpack_archive(zipped, tmp_path / "out-zip") == tmp_path / "out-zip"


@pytest.mark.skipif(shutil.which("zip") is None, reason="Info-ZIP's zip is not installed")
def test_a_folder_zipped_by_info_zip_with_its_directory_entries_unpacks(
    tiny_log: Path, tmp_path: Path
) -> None:
    """``cd LOGDIR && zip -r log.zip .``, as Info-ZIP (and most zip tools) writes it: an
    entry per folder (``sensors/``) beside the files."""
    archive = tmp_path / "log.zip"
    subprocess.run(["zip", "-qr", str(archive), "."], cwd=tiny_log, check=True)
    with zipfile.ZipFile(archive) as zf:
        assert any(n.endswith("/") for n in zf.namelist())
    root = unpack_archive(archive, tmp_path / "out")
    assert read_log(root).frames == read_log(tiny_log).frames
    # And zipped from outside, the log's folder as the archive's one top-level folder.
    outer = tmp_path / "outer.zip"
    subprocess.run(["zip", "-qr", str(outer), tiny_log.name], cwd=tiny_log.parent, check=True)
    assert read_log(unpack_archive(outer, tmp_path / "out-outer")).frames


def test_a_file_member_without_a_path_is_still_refused(tmp_path: Path) -> None:
    archive = tmp_path / "x.tar"
    with tarfile.open(archive, "w") as tf:
        info = _info(".", tarfile.REGTYPE)
        info.size = 1
        tf.addfile(info, io.BytesIO(b"x"))
    with pytest.raises(ArchiveError, match="empty path"):
        unpack_archive(archive, tmp_path / "out")


def _long_name_bomb(path: Path, declared: int, written: int, kind: bytes = b"L") -> Path:
    """A .tar.gz whose first header is a GNU long-name (or pax) header declaring
    ``declared`` bytes, followed by ``written`` bytes of name: tiny compressed."""
    import gzip

    header = tarfile.TarInfo("././@LongLink")
    header.type = kind
    header.size = declared
    block = header.tobuf(format=tarfile.GNU_FORMAT) if kind == b"L" else None
    if block is None:
        header.name = "pax_header"
        block = header.tobuf(format=tarfile.USTAR_FORMAT)
    with gzip.open(path, "wb", compresslevel=1) as gz:
        gz.write(block[:512])
        chunk = b"a" * (1 << 20)
        for _ in range(written >> 20):
            gz.write(chunk)
    return path


@pytest.mark.parametrize("kind", [b"L", b"x"])
def test_an_oversized_extended_header_is_refused_before_it_is_read(
    tmp_path: Path, kind: bytes
) -> None:
    archive = _long_name_bomb(tmp_path / "bomb.tar.gz", 300 << 20, 2 << 20, kind)
    with pytest.raises(ArchiveError) as info:
        unpack_archive(archive, tmp_path / "out")
    message = str(info.value)
    assert "bomb.tar.gz" in message and "header declares 314572800 bytes" in message
    assert len(message) < 300
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_a_long_name_bomb_does_not_fill_memory(tmp_path: Path) -> None:
    """The issue's archive: a few hundred KB of gzip whose long-name header declares, and
    holds, 300 MiB. Unpacked in a process of its own, whose peak memory is then read."""
    archive = _long_name_bomb(tmp_path / "bomb.tar.gz", 300 << 20, 300 << 20)
    assert archive.stat().st_size < 2 << 20
    code = (
        "import resource, sys\n"
        "from pathlib import Path\n"
        "from soac.log import ArchiveError, unpack_archive\n"
        "before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        "try:\n"
        "    unpack_archive(Path(sys.argv[1]), Path(sys.argv[2]))\n"
        "except ArchiveError as exc:\n"
        "    print('refused:', str(exc)[:200])\n"
        "after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        "print('grew_kb', after - before)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(archive), str(tmp_path / "out")],
        capture_output=True, text=True, check=True, timeout=120,
    ).stdout  # fmt: skip
    assert "refused:" in out and "header declares" in out, out
    grew_mb = int(out.split("grew_kb")[1]) / 1024
    assert grew_mb < 50, out  # reading the 300 MiB name would grow it by 300 MiB or more
