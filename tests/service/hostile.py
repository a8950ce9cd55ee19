"""The hostile-input corpus: each case a drive-log upload built to break something.

``CASES`` maps a name to a builder that writes the upload's bytes from a valid tiny log
folder, and to the words the refusal must contain (the field or file it names).
"""

from __future__ import annotations

import contextlib
import gzip
import io
import shutil
import stat
import tarfile
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from tests.helpers import edit_manifest, write_tiny_log

Build = Callable[[Path, Path], bytes]
"""``(valid log folder to mutate, scratch folder) -> upload bytes``."""


class Filler(io.RawIOBase):
    """``size`` bytes of ``block`` over and over (zeros by default), never held at once."""

    def __init__(self, size: int, block: bytes = bytes(1 << 16)) -> None:
        self.left = size
        self.block = block

    def readable(self) -> bool:
        return True

    def readinto(self, b: bytearray) -> int:  # type: ignore[override]
        n = min(len(b), self.left, len(self.block))
        b[:n] = self.block[:n]
        self.left -= n
        return n


def tar_of(root: Path, extra: Callable[[tarfile.TarFile], None] | None = None) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tf:
        for p in sorted(root.rglob("*")):
            tf.add(p, arcname=str(p.relative_to(root)), recursive=False)
        if extra is not None:
            extra(tf)
    return buf.getvalue()


def _member(tf: tarfile.TarFile, name: str, data: bytes = b"x", **attrs: object) -> None:
    info = tarfile.TarInfo(name)
    info.size = len(data)
    for k, v in attrs.items():
        setattr(info, k, v)
    tf.addfile(info, io.BytesIO(data) if info.isfile() else None)


def _manifest(change: Callable[[dict], None]) -> Build:
    def build(root: Path, tmp: Path) -> bytes:
        edit_manifest(root, change)
        return tar_of(root)

    return build


def _edit_csv(rel: str, change: Callable[[list[str]], list[str]]) -> Build:
    def build(root: Path, tmp: Path) -> bytes:
        path = root / rel
        path.write_text("\n".join(change(path.read_text().splitlines())) + "\n")
        return tar_of(root)

    return build


def _swap(i: int, j: int) -> Callable[[list[str]], list[str]]:
    def change(lines: list[str]) -> list[str]:
        lines[i], lines[j] = lines[j], lines[i]
        return lines

    return change


def _dup(lines: list[str]) -> list[str]:
    lines[2] = lines[1].split(",")[0] + "," + lines[2].split(",")[1]
    return lines


def _replace_file(rel_glob: str, write: Callable[[Path], None]) -> Build:
    def build(root: Path, tmp: Path) -> bytes:
        target = sorted(root.glob(rel_glob))[0]
        write(target)
        return tar_of(root)

    return build


def _pickled_npy(path: Path) -> None:
    np.save(path, np.array([{"evil": 1}], dtype=object), allow_pickle=True)


def _empty_cloud(path: Path) -> None:
    np.save(path, np.zeros((0, 4), dtype=np.float32))


def _wrong_size(path: Path) -> None:
    Image.fromarray(np.zeros((10, 10, 3), dtype=np.uint8)).save(path)


def _bomb_png(path: Path) -> None:
    # 30000 x 30000 pixels of one colour: a few hundred KB on disk, 2.7 GB decoded.
    Image.new("L", (30000, 30000)).save(path, optimize=True)


def _tar_bomb(root: Path, tmp: Path) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tf:
        info = tarfile.TarInfo("manifest.json")
        size = 64 << 20  # far past the tests' unpack cap, a few dozen KB compressed

        info.size = size
        tf.addfile(info, Filler(size))
    return buf.getvalue()


def _zip_bomb(root: Path, tmp: Path) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for k in range(4):
            zf.writestr(f"pad{k}.bin", bytes(24 << 20))
    return buf.getvalue()


def _many_members(root: Path, tmp: Path) -> bytes:
    def extra(tf: tarfile.TarFile) -> None:
        for k in range(3000):
            _member(tf, f"junk/{k}.txt")

    return tar_of(root, extra)


def _extended_header_bomb(kind: bytes, written: int) -> Build:
    """A .tar.gz whose first header is a GNU long-name (``L``) or pax (``x``) header
    declaring 300 MiB, followed by ``written`` bytes of name: a few hundred KB compressed.
    ``tarfile`` would read the whole declared size into memory, and echo it in its error."""

    def build(root: Path, tmp: Path) -> bytes:
        header = tarfile.TarInfo("././@LongLink" if kind == b"L" else "pax_header")
        header.type = kind
        header.size = 300 << 20
        fmt = tarfile.GNU_FORMAT if kind == b"L" else tarfile.USTAR_FORMAT
        buf = io.BytesIO()
        with gzip.GzipFile(fileobj=buf, mode="wb", compresslevel=1) as gz:
            gz.write(header.tobuf(format=fmt)[:512])
            chunk = b"a" * (1 << 20)
            for _ in range(written >> 20):
                gz.write(chunk)
        return buf.getvalue()

    return build


def _long_member_name(root: Path, tmp: Path) -> bytes:
    """A member whose name, 580 KB under the header cap, no file system can hold."""

    def extra(tf: tarfile.TarFile) -> None:
        _member(tf, "/".join(["d" * 200] * 2900) + "/x.txt")  # a pax header holds the name

    return tar_of(root, extra)


def _zip_of(root: Path) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for p in sorted(root.rglob("*")):
            if p.is_file():
                zf.write(p, str(p.relative_to(root)))
    return buf.getvalue()


def _zip_symlink(root: Path, tmp: Path) -> bytes:
    buf = io.BytesIO(_zip_of(root))
    with zipfile.ZipFile(buf, "a") as zf:
        info = zipfile.ZipInfo("sensors/link")
        info.external_attr = (stat.S_IFLNK | 0o777) << 16
        zf.writestr(info, "/etc/passwd")
    return buf.getvalue()


def _mislabelled(root: Path, tmp: Path) -> bytes:
    # A zip sent as gzip: the content decides, and the refusal says what it found.
    return _zip_of(root)[:-200]


def _truncated(root: Path, tmp: Path) -> bytes:
    data = tar_of(root)
    return data[: len(data) // 2]


def _trajectory_misses_frames(root: Path, tmp: Path) -> bytes:
    path = root / "trajectory.csv"
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:20]) + "\n")  # ends before the first frame
    return tar_of(root)


def _missing_file(root: Path, tmp: Path) -> bytes:
    sorted((root / "sensors" / "cam_left" / "images").glob("*.png"))[0].unlink()
    return tar_of(root)


def _gzip_not_tar(root: Path, tmp: Path) -> bytes:
    return gzip.compress(b"just some text, not a tar" * 100)


def _link(kind: str) -> Build:
    def build(root: Path, tmp: Path) -> bytes:
        def extra(tf: tarfile.TarFile) -> None:
            if kind == "symlink":
                _member(tf, "sensors/evil", b"", type=tarfile.SYMTYPE, linkname="/etc/passwd")
            elif kind == "hardlink":
                _member(tf, "sensors/evil", b"", type=tarfile.LNKTYPE, linkname="/etc/passwd")
            elif kind == "chardev":
                _member(tf, "sensors/null", b"", type=tarfile.CHRTYPE, devmajor=1, devminor=3)
            elif kind == "fifo":
                _member(tf, "sensors/pipe", b"", type=tarfile.FIFOTYPE)
            elif kind == "dotdot":
                _member(tf, "../../escaped.txt", b"gotcha")
            elif kind == "absolute":
                _member(tf, "/tmp/soac-absolute-escape.txt", b"gotcha")

        return tar_of(root, extra)

    return build


@dataclass(frozen=True)
class Case:
    build: Build
    words: tuple[str, ...]
    """Each must appear in the refusal (case-insensitive)."""


def _set(path: list[object], value: object) -> Callable[[dict], None]:
    def change(d: dict) -> None:
        node: object = d
        for key in path[:-1]:
            node = node[key]  # type: ignore[index]
        node[path[-1]] = value  # type: ignore[index]

    return change


CASES: dict[str, Case] = {
    "dotdot": Case(_link("dotdot"), ("..",)),
    "absolute-path": Case(_link("absolute"), ("absolute",)),
    "symlink": Case(_link("symlink"), ("link",)),
    "hardlink": Case(_link("hardlink"), ("link",)),
    "device-file": Case(_link("chardev"), ("not a regular file",)),
    "fifo": Case(_link("fifo"), ("not a regular file",)),
    "zip-symlink": Case(_zip_symlink, ("link",)),
    "tar-bomb": Case(_tar_bomb, ("bytes",)),
    "zip-bomb": Case(_zip_bomb, ("bytes",)),
    "too-many-members": Case(_many_members, ("members",)),
    "long-name-bomb": Case(
        _extended_header_bomb(b"L", 300 << 20), ("long-name", "header declares")
    ),
    "pax-bomb": Case(_extended_header_bomb(b"x", 2 << 20), ("pax", "header declares")),
    "long-member-name": Case(_long_member_name, ("cannot be unpacked", "d" * 200)),
    "truncated": Case(_truncated, ("truncated",)),
    "mislabelled": Case(_mislabelled, ("zip",)),
    "gzip-not-tar": Case(_gzip_not_tar, ("tar",)),
    "wrong-type": Case(_manifest(_set(["sensors", 1, "width"], "wide")), ("sensors[1].width",)),
    "nan": Case(
        _manifest(_set(["sensors", 1, "intrinsics", "fx"], float("nan"))),
        ("sensors[1].intrinsics.fx",),
    ),
    "infinity": Case(
        _manifest(_set(["sensors", 2, "prior", "translation", 0], float("inf"))),
        ("sensors[2].prior.translation",),
    ),
    "non-unit-quaternion": Case(
        _manifest(_set(["sensors", 2, "prior", "rotation"], [2, 0, 0, 0])),
        ("sensors[2].prior.rotation",),
    ),
    "non-monotonic": Case(
        _edit_csv("sensors/cam_left/frames.csv", _swap(1, 2)), ("sensors/cam_left/frames.csv",)
    ),
    "duplicate-stamp": Case(
        _edit_csv("sensors/lidar_top/frames.csv", _dup), ("sensors/lidar_top/frames.csv",)
    ),
    "trajectory-duplicate": Case(_edit_csv("trajectory.csv", _dup), ("trajectory.csv",)),
    "missing-file": Case(_missing_file, ("sensors/cam_left",)),
    "wrong-size-image": Case(
        _replace_file("sensors/cam_front/images/*.png", _wrong_size), ("sensors/cam_front/images",)
    ),
    "decompression-bomb-image": Case(
        _replace_file("sensors/cam_left/images/*.png", _bomb_png), ("sensors/cam_left/images",)
    ),
    "pickled-npy": Case(
        _replace_file("sensors/lidar_top/points/*.npy", _pickled_npy), ("sensors/lidar_top/points",)
    ),
    "empty-point-cloud": Case(
        _replace_file("sensors/lidar_top/points/*.npy", _empty_cloud), ("sensors/lidar_top/points",)
    ),
    "trajectory-misses-frames": Case(_trajectory_misses_frames, ("trajectory",)),
}


def build_case(name: str, scratch: Path) -> bytes:
    """The upload bytes of case ``name``, built in ``scratch`` (emptied first)."""
    if scratch.exists():
        shutil.rmtree(scratch)
    scratch.mkdir(parents=True)
    root = write_tiny_log(scratch / "log")
    # A path-escape that did land while building would land here, where it is looked for.
    with contextlib.chdir(scratch):
        return CASES[name].build(root, scratch)
