"""Archive unpacking at its edges: caps exactly at and one past their limits, the exact
messages users read, path normalisation, zip and tar member kinds, and clean-up on failure."""

from __future__ import annotations

import gzip
import io
import re
import stat
import tarfile
import zipfile
from pathlib import Path, PurePosixPath

import pytest

from soac.log import ArchiveError, ArchiveLimits, pack_directory, unpack_archive
from soac.log.archive import (
    _CHUNK,
    MAX_HEADER_BYTES,
    _Budget,
    _safe_relative,
    _target_for,
    is_archive,
    unpack_safely,
)


def _tar(
    path: Path, members: list[tuple[str, bytes | None]], kind: bytes = tarfile.REGTYPE
) -> Path:
    """A tar of ``(name, data)`` members; ``None`` data makes a folder entry."""
    with tarfile.open(path, "w", format=tarfile.GNU_FORMAT) as tf:
        for name, data in members:
            info = tarfile.TarInfo(name)
            if data is None:
                info.type = tarfile.DIRTYPE
                tf.addfile(info)
            else:
                info.type = kind
                info.size = len(data)
                tf.addfile(info, io.BytesIO(data))
    return path


def _zip(path: Path, members: list[tuple[str | zipfile.ZipInfo, bytes]]) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in members:
            zf.writestr(name, data)
    return path


def _refusal(archive: Path, dest: Path, limits: ArchiveLimits | None = None) -> str:
    with pytest.raises(ArchiveError) as info:
        unpack_safely(archive, dest, limits)
    return str(info.value)


# --- paths -------------------------------------------------------------------------------


def test_messages_name_the_archive_and_the_member(tmp_path: Path) -> None:
    tar = _tar(tmp_path / "bad.tar", [("../evil.txt", b"x")])
    assert _refusal(tar, tmp_path / "o1") == (
        "bad.tar: member '../evil.txt' escapes the archive root with '..'"
    )
    tar = _tar(tmp_path / "abs.tar", [("/etc/evil", b"x")])
    assert _refusal(tar, tmp_path / "o2") == "abs.tar: member '/etc/evil' has an absolute path"
    tar = _tar(tmp_path / "empty.tar", [(".", b"x")])
    assert _refusal(tar, tmp_path / "o3") == "empty.tar: member '.' has an empty path"


@pytest.mark.parametrize(
    ("name", "text"),
    [
        ("..\\evil.txt", "escapes"),
        ("a\\..\\..\\evil.txt", "escapes"),
        ("\\abs.txt", "absolute"),
        ("C:", "absolute"),
        ("d:\\x.txt", "absolute"),
    ],
)
def test_windows_style_zip_names_are_checked_too(tmp_path: Path, name: str, text: str) -> None:
    archive = _zip(tmp_path / "win.zip", [("manifest.json", b"{}"), (zipfile.ZipInfo(name), b"x")])
    assert text in _refusal(archive, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    assert not (tmp_path / "evil.txt").exists()


def test_redundant_separators_and_dots_are_normalised(tmp_path: Path) -> None:
    archive = _zip(
        tmp_path / "dots.zip",
        [("a//b.txt", b"1"), ("c/./d.txt", b"2"), ("e\\f.txt", b"3"), ("g", b"4")],
    )
    out = unpack_safely(archive, tmp_path / "out")
    assert (out / "a" / "b.txt").read_bytes() == b"1"
    assert (out / "c" / "d.txt").read_bytes() == b"2"
    assert (out / "e" / "f.txt").read_bytes() == b"3"
    assert (out / "g").read_bytes() == b"4"
    assert sorted(p.name for p in out.iterdir()) == ["a", "c", "e", "g"]


def test_safe_relative_refuses_a_nul_byte() -> None:
    # Neither reader can deliver one (both cut names at NUL); the check guards other callers.
    with pytest.raises(ArchiveError, match=re.escape("x.tar: member 'a\\x00b' has a NUL byte")):
        _safe_relative("a\x00b", Path("x.tar"))
    assert _safe_relative("./", Path("x.tar"), is_dir=True) is None
    with pytest.raises(ArchiveError, match="empty path"):  # a member is a file unless told
        _safe_relative("./", Path("x.tar"))
    assert _safe_relative("a/b", Path("x.tar")) == PurePosixPath("a/b")


def test_names_in_errors_are_cut_at_200_characters(tmp_path: Path) -> None:
    exact = "../" + "n" * 197
    archive = _zip(tmp_path / "a.zip", [(exact, b"x")])
    assert _refusal(archive, tmp_path / "o1") == (
        f"a.zip: member {exact!r} escapes the archive root with '..'"
    )
    longer = exact + "m"
    archive = _zip(tmp_path / "b.zip", [(longer, b"x")])
    shown = repr(longer[:200] + "…")
    assert _refusal(archive, tmp_path / "o2") == (
        f"b.zip: member {shown} escapes the archive root with '..'"
    )


def test_a_target_reached_through_a_link_is_refused(tmp_path: Path) -> None:
    dest = tmp_path / "dest"
    dest.mkdir()
    (dest / "inside").mkdir()
    (dest / "out").symlink_to(tmp_path)
    assert _target_for(dest, PurePosixPath("inside/x"), Path("a.tar"), "m") == dest / "inside" / "x"
    with pytest.raises(ArchiveError, match=r"^a\.tar: member 'out/x' resolves outside the target$"):
        _target_for(dest, PurePosixPath("out/x"), Path("a.tar"), "out/x")


# --- tar headers -------------------------------------------------------------------------


def _extended_header(path: Path, kind: bytes, declared: int) -> Path:
    """A .tar.gz that starts with one extended header (long name or pax) declaring
    ``declared`` bytes and holding that many bytes of name."""
    header = tarfile.TarInfo("././@LongLink")
    header.type = kind
    header.size = declared
    with gzip.open(path, "wb", compresslevel=1) as gz:
        gz.write(header.tobuf(format=tarfile.USTAR_FORMAT)[:512])
        gz.write(b"a" * declared)
    return path


@pytest.mark.parametrize(
    ("kind", "word"), [(b"L", "long-name"), (b"K", "long-name"), (b"x", "pax"), (b"g", "pax")]
)
def test_an_extended_header_one_byte_over_the_cap_is_refused(
    tmp_path: Path, kind: bytes, word: str
) -> None:
    archive = _extended_header(tmp_path / "h.tar.gz", kind, MAX_HEADER_BYTES + 1)
    assert _refusal(archive, tmp_path / "out") == (
        f"h.tar.gz: a {word} header declares {MAX_HEADER_BYTES + 1} bytes, over the "
        f"{MAX_HEADER_BYTES}-byte cap on a tar header"
    )


def test_an_extended_header_at_the_cap_is_read(tmp_path: Path) -> None:
    # At the cap the header is read; this archive then ends where its member should start.
    archive = _extended_header(tmp_path / "h.tar.gz", b"L", MAX_HEADER_BYTES)
    message = _refusal(archive, tmp_path / "out")
    assert "header declares" not in message
    assert message.startswith("h.tar.gz: ")


def test_a_long_name_under_the_cap_unpacks(tmp_path: Path) -> None:
    name = "/".join(["d" * 100] * 3) + "/file.txt"
    archive = _tar(tmp_path / "long.tar", [(name, b"ok")])
    out = unpack_safely(archive, tmp_path / "out")
    assert (out / name).read_bytes() == b"ok"


@pytest.mark.parametrize("suffix", [".tar", ".zip"])
def test_a_name_the_file_system_refuses_is_named_cut_without_the_target_path(
    tmp_path: Path, suffix: str
) -> None:
    # 290 components of 200 characters: within a zip's 64 KiB name, past the file system's.
    name = "/".join(["d" * 200] * 290) + "/x.txt"
    make = _tar if suffix == ".tar" else _zip
    archive = make(tmp_path / f"long{suffix}", [(name, b"x")])
    dest = tmp_path / "target-folder"
    message = _refusal(archive, dest)
    assert message == f"long{suffix}: member '{'d' * 200}…' cannot be unpacked (File name too long)"
    assert "target-folder" not in message


def test_a_readers_own_words_are_cut(tmp_path: Path) -> None:
    from soac.log.archive import _failure

    long = ValueError("y" * 10_000)
    message = str(_failure(Path("a.tar"), "tar", None, long))
    assert message == f"a.tar: truncated or corrupt tar archive ({'y' * 200}…)"
    path = OSError(36, "File name too long", "/srv/soac/uploads/secret")
    assert "secret" not in str(_failure(Path("a.tar"), "tar", None, path))


# --- caps --------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".tar", ".zip"])
def test_member_cap_is_exact(tmp_path: Path, suffix: str) -> None:
    members = [(f"f{i}", b"") for i in range(5)]
    make = _tar if suffix == ".tar" else _zip
    archive = make(tmp_path / f"many{suffix}", members)
    unpack_safely(archive, tmp_path / "ok", ArchiveLimits(max_members=5))
    assert len(list((tmp_path / "ok").iterdir())) == 5
    assert _refusal(archive, tmp_path / "no", ArchiveLimits(max_members=4)) == (
        f"many{suffix}: more than 4 members (at 'f4')"
    )


@pytest.mark.parametrize("suffix", [".tar", ".zip"])
def test_file_cap_is_exact(tmp_path: Path, suffix: str) -> None:
    make = _tar if suffix == ".tar" else _zip
    archive = make(tmp_path / f"f{suffix}", [("a.bin", b"x" * 100)])
    unpack_safely(archive, tmp_path / "ok", ArchiveLimits(max_file_bytes=100))
    assert (tmp_path / "ok" / "a.bin").stat().st_size == 100
    message = _refusal(archive, tmp_path / "no", ArchiveLimits(max_file_bytes=99))
    if suffix == ".zip":  # the zip's declared size is checked before a byte is read
        assert message == f"f{suffix}: member 'a.bin' declares 100 bytes, over the 99-byte cap"
    else:
        assert message == f"f{suffix}: member 'a.bin' unpacks to more than 99 bytes"


def test_zip_bytes_are_counted_while_reading(tmp_path: Path) -> None:
    """Past the declared-size check, a zip member is still stopped by the bytes written (a
    header can under-declare)."""
    archive = _zip(tmp_path / "lie.zip", [("a.bin", b"x" * 100)])
    limits = ArchiveLimits(max_file_bytes=99)
    budget = _Budget(limits, archive)
    expected = r"^lie\.zip: member 'a\.bin' unpacks to more than 99"
    with (
        zipfile.ZipFile(archive) as zf,
        zf.open("a.bin") as src,
        pytest.raises(ArchiveError, match=expected),
    ):
        budget.copy(src, tmp_path / "a.bin", "a.bin")


@pytest.mark.parametrize("suffix", [".tar", ".zip"])
def test_total_cap_is_exact(tmp_path: Path, suffix: str) -> None:
    make = _tar if suffix == ".tar" else _zip
    archive = make(tmp_path / f"t{suffix}", [("a", b"x" * 60), ("b", b"y" * 40)])
    unpack_safely(archive, tmp_path / "ok", ArchiveLimits(max_total_bytes=100))
    assert (tmp_path / "ok" / "b").read_bytes() == b"y" * 40
    assert _refusal(archive, tmp_path / "no", ArchiveLimits(max_total_bytes=99)) == (
        f"t{suffix}: unpacks to more than 99 bytes in all (at 'b')"
    )


class _Recording(io.BytesIO):
    def __init__(self, data: bytes) -> None:
        super().__init__(data)
        self.asked: list[int | None] = []

    def read(self, size: int | None = -1) -> bytes:
        self.asked.append(size)
        return super().read(size)


def test_members_are_copied_in_bounded_chunks(tmp_path: Path) -> None:
    data = bytes(range(256)) * ((3 * _CHUNK) // 256 + 7)
    src = _Recording(data)
    budget = _Budget(ArchiveLimits(), tmp_path / "x.tar")
    budget.copy(src, tmp_path / "member", "member")
    assert (tmp_path / "member").read_bytes() == data
    assert src.asked and all(size == 1 << 20 for size in src.asked)
    assert budget.total == len(data)


def test_copy_never_overwrites(tmp_path: Path) -> None:
    (tmp_path / "member").write_bytes(b"mine")
    with pytest.raises(FileExistsError):
        _Budget(ArchiveLimits(), tmp_path / "x.tar").copy(
            io.BytesIO(b"new"), tmp_path / "member", "m"
        )
    assert (tmp_path / "member").read_bytes() == b"mine"


# --- member kinds ------------------------------------------------------------------------


def test_an_unknown_tar_member_type_is_refused(tmp_path: Path) -> None:
    archive = _tar(tmp_path / "v.tar", [("volume", b"")], kind=b"V")
    assert _refusal(archive, tmp_path / "out") == (
        "v.tar: member 'volume' is not a regular file or folder"
    )


def test_tar_link_message_is_exact(tmp_path: Path) -> None:
    archive = tmp_path / "l.tar"
    with tarfile.open(archive, "w") as tf:
        info = tarfile.TarInfo("ln")
        info.type = tarfile.SYMTYPE
        info.linkname = "x"
        tf.addfile(info)
    assert _refusal(archive, tmp_path / "out") == "l.tar: member 'ln' is a link"


def test_folder_entries_before_after_and_without_their_files(tmp_path: Path) -> None:
    tar = _tar(tmp_path / "d.tar", [("a/x", b"1"), ("a", None), ("b", None), ("b/y", b"2")])
    out = unpack_safely(tar, tmp_path / "t")
    assert (out / "a" / "x").read_bytes() == b"1" and (out / "b" / "y").read_bytes() == b"2"
    archive = _zip(
        tmp_path / "d.zip",
        [("a/x", b"1"), ("a/", b""), ("p/q/", b""), ("b/", b""), ("b/y", b"2")],
    )
    out = unpack_safely(archive, tmp_path / "z")
    assert (out / "a" / "x").read_bytes() == b"1" and (out / "b" / "y").read_bytes() == b"2"
    assert (out / "p" / "q").is_dir()


def _zip_member(name: str, mode: int) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo(name)
    info.external_attr = mode << 16
    return info


def test_zip_member_kinds(tmp_path: Path) -> None:
    archive = _zip(
        tmp_path / "k.zip",
        [(_zip_member("reg", stat.S_IFREG | 0o644), b"r"), (_zip_member("plain", 0), b"p")],
    )
    out = unpack_safely(archive, tmp_path / "ok")
    assert (out / "reg").read_bytes() == b"r" and (out / "plain").read_bytes() == b"p"
    for name, mode in [("fifo", stat.S_IFIFO), ("chr", stat.S_IFCHR), ("sock", stat.S_IFSOCK)]:
        bad = _zip(tmp_path / f"{name}.zip", [(_zip_member(name, mode | 0o644), b"")])
        assert _refusal(bad, tmp_path / f"o-{name}") == (
            f"{name}.zip: member '{name}' is not a regular file or folder"
        )
    link = _zip(tmp_path / "ln.zip", [(_zip_member("ln", stat.S_IFLNK | 0o777), b"/etc")])
    assert _refusal(link, tmp_path / "o-ln") == "ln.zip: member 'ln' is a link"


def test_a_zip_duplicate_is_refused_by_name(tmp_path: Path) -> None:
    with pytest.warns(UserWarning, match="Duplicate name"):
        archive = _zip(tmp_path / "dup.zip", [("m.json", b"1"), ("m.json", b"2")])
    message = _refusal(archive, tmp_path / "out")
    assert message.startswith("dup.zip: member ") and message.endswith("m.json' appears twice")


def test_unreadable_and_corrupt_zips(tmp_path: Path) -> None:
    good = _zip(tmp_path / "good.zip", [("a.txt", b"hello world " * 50)])
    data = good.read_bytes()
    broken_directory = tmp_path / "dir.zip"
    broken_directory.write_bytes(data.replace(b"PK\x01\x02", b"PK\x09\x09"))
    assert _refusal(broken_directory, tmp_path / "o1").startswith(
        "dir.zip: not a readable zip archive ("
    )
    corrupt = tmp_path / "crc.zip"
    corrupt.write_bytes(data.replace(b"hello world", b"HELLO WORLD", 1))
    assert _refusal(corrupt, tmp_path / "o2").startswith(
        "crc.zip: truncated or corrupt zip archive ("
    )
    assert not (tmp_path / "o1").exists() and not (tmp_path / "o2").exists()


def test_unreadable_and_corrupt_tars(tmp_path: Path) -> None:
    junk = tmp_path / "junk.tar"
    junk.write_bytes(b"\x01" * 1000)
    assert _refusal(junk, tmp_path / "o1").startswith("junk.tar: not a readable tar archive (")
    good = _tar(tmp_path / "good.tar", [("a", b"x" * 5000), ("b", b"y" * 5000)])
    cut = tmp_path / "cut.tar"
    cut.write_bytes(good.read_bytes()[:3000])
    assert _refusal(cut, tmp_path / "o2").startswith("cut.tar: truncated or corrupt tar archive (")


# --- targets and results -----------------------------------------------------------------


def test_a_refused_archive_leaves_an_existing_target_empty(tmp_path: Path) -> None:
    archive = _tar(tmp_path / "x.tar", [("d/e/f", b"1"), ("g", b"2"), ("../bad", b"3")])
    dest = tmp_path / "existing"
    dest.mkdir()
    with pytest.raises(ArchiveError, match="escapes"):
        unpack_safely(archive, dest)
    assert dest.is_dir() and list(dest.iterdir()) == []


def test_a_refused_check_cleans_up_too(tmp_path: Path) -> None:
    archive = _tar(tmp_path / "x.tar", [("d/f", b"1")])

    def refuse(folder: Path) -> Path:
        raise ArchiveError("not wanted")

    with pytest.raises(ArchiveError, match="not wanted"):
        unpack_safely(archive, tmp_path / "new", check=refuse)
    assert not (tmp_path / "new").exists()


def test_unpacks_into_a_new_nested_folder_and_returns_it(tmp_path: Path) -> None:
    archive = _tar(tmp_path / "x.tar", [("f", b"1")])
    dest = tmp_path / "a" / "b" / "c"
    assert unpack_safely(archive, dest) == dest
    assert (dest / "f").read_bytes() == b"1"


def test_the_log_root_ignores_hidden_entries(tiny_log: Path, tmp_path: Path) -> None:
    archive = tmp_path / "log.tar"
    with tarfile.open(archive, "w") as tf:
        tf.add(tiny_log, arcname="drive")
        info = tarfile.TarInfo(".DS_Store")
        tf.addfile(info, io.BytesIO(b""))
    assert unpack_archive(archive, tmp_path / "out") == tmp_path / "out" / "drive"


def test_the_log_root_message_names_the_archive(tmp_path: Path) -> None:
    archive = _tar(tmp_path / "deep.tar", [("a/b/manifest.json", b"{}")])
    assert _refusal_of_root(archive, tmp_path / "out") == (
        "deep.tar: manifest.json is neither at the archive root nor inside a single "
        "top-level folder"
    )
    two = _tar(tmp_path / "two.tar", [("a/manifest.json", b"{}"), ("b/x", b"")])
    assert "two.tar: manifest.json is neither" in _refusal_of_root(two, tmp_path / "out2")
    file_root = _tar(tmp_path / "file.tar", [("manifest.json/", None)])
    assert "file.tar: manifest.json is neither" in _refusal_of_root(file_root, tmp_path / "o3")


def _refusal_of_root(archive: Path, dest: Path) -> str:
    with pytest.raises(ArchiveError) as info:
        unpack_archive(archive, dest)
    assert not dest.exists()
    return str(info.value)


# --- packing -----------------------------------------------------------------------------


def test_pack_directory_kinds(tiny_log: Path, tmp_path: Path) -> None:
    zipped = pack_directory(tiny_log, tmp_path / "log.zip")
    with zipfile.ZipFile(zipped) as zf:
        infos = zf.infolist()
    assert infos and all(i.compress_type == zipfile.ZIP_DEFLATED for i in infos)
    assert all(not i.is_dir() for i in infos)
    assert sorted(i.filename for i in infos) == sorted(
        p.relative_to(tiny_log).as_posix() for p in tiny_log.rglob("*") if p.is_file()
    )
    for suffix in (".tar.gz", ".tgz", ".TGZ"):
        packed = pack_directory(tiny_log, tmp_path / f"log{suffix}")
        assert packed.read_bytes()[:2] == b"\x1f\x8b", suffix
    plain = pack_directory(tiny_log, tmp_path / "log.tar")
    assert plain.read_bytes()[:2] != b"\x1f\x8b"
    with tarfile.open(plain) as tf:
        assert all(m.isfile() for m in tf.getmembers())
    with pytest.raises(ArchiveError) as info:
        pack_directory(tiny_log, tmp_path / "log.rar")
    assert str(info.value) == "log.rar: unknown archive suffix (use .tar, .tar.gz, .tgz, .zip)"
    assert not (tmp_path / "log.rar").exists()


def test_is_archive(tmp_path: Path) -> None:
    for name in ("a.tar", "b.TAR.GZ", "c.tgz", "d.Zip"):
        (tmp_path / name).write_bytes(b"")
        assert is_archive(tmp_path / name), name
    (tmp_path / "e.rar").write_bytes(b"")
    assert not is_archive(tmp_path / "e.rar")
    (tmp_path / "folder.zip").mkdir()
    assert not is_archive(tmp_path / "folder.zip")
    assert not is_archive(tmp_path / "missing.zip")
