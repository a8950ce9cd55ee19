"""Safe unpacking of drive-log archives (``.tar``, ``.tar.gz``, ``.tgz``, ``.zip``).

Uploaded archives are hostile until proven otherwise: every member is checked before a byte
is written, only regular files and folders are created, and the bytes actually written are
counted (headers can lie), so path escapes, links, device files and decompression bombs are
refused with an error that names the member.
"""

from __future__ import annotations

import shutil
import stat
import tarfile
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import BinaryIO

ARCHIVE_SUFFIXES = (".tar", ".tar.gz", ".tgz", ".zip")
_CHUNK = 1 << 20
MAX_HEADER_BYTES = 1 << 20
"""Largest GNU long-name or pax extended header read: ``tarfile`` reads such a header's whole
declared size into memory, which the member caps do not count."""
_SHOWN_NAME = 200


class ArchiveError(ValueError):
    """An archive that cannot be unpacked safely; the message names the archive or member."""


@dataclass(frozen=True)
class ArchiveLimits:
    """Caps that bound what one archive may unpack to."""

    max_total_bytes: int = 8 << 30
    """Bytes written over all members together."""
    max_members: int = 200_000
    """Number of members (files and folders)."""
    max_file_bytes: int = 1 << 30
    """Bytes of any one member."""


def is_archive(path: Path) -> bool:
    name = path.name.lower()
    return path.is_file() and name.endswith(ARCHIVE_SUFFIXES)


def _safe_relative(name: str, archive: Path, is_dir: bool = False) -> PurePosixPath | None:
    """The member's path as a relative path that cannot leave the target folder; ``None`` for
    a folder entry of the root itself (``.`` or ``./``, as ``tar -C DIR .`` writes it)."""
    cleaned = name.replace("\\", "/")
    if cleaned.startswith("/") or (len(cleaned) > 1 and cleaned[1] == ":"):
        raise ArchiveError(f"{archive.name}: member {_shown(name)} has an absolute path")
    parts = [p for p in PurePosixPath(cleaned).parts if p not in ("", ".")]
    if any(p == ".." for p in parts):
        raise ArchiveError(
            f"{archive.name}: member {_shown(name)} escapes the archive root with '..'"
        )
    if not parts:
        if is_dir:
            return None
        raise ArchiveError(f"{archive.name}: member {_shown(name)} has an empty path")
    if any("\x00" in p for p in parts):
        raise ArchiveError(f"{archive.name}: member {_shown(name)} has a NUL byte in its path")
    return PurePosixPath(*parts)


def _failure(archive: Path, kind: str, name: str | None, exc: BaseException) -> ArchiveError:
    """The refusal of an error met while unpacking member ``name`` (``None`` before the
    first): it names the member, cut, never the path it was being written to (the
    service's storage), and the reader's own words are cut too."""
    if isinstance(exc, OSError) and exc.filename is not None and name is not None:
        if isinstance(exc, FileExistsError):
            return ArchiveError(f"{archive.name}: member {_shown(name)} appears twice")
        why = exc.strerror or type(exc).__name__
        return ArchiveError(f"{archive.name}: member {_shown(name)} cannot be unpacked ({why})")
    return ArchiveError(f"{archive.name}: truncated or corrupt {kind} archive ({_words(exc)})")


def _words(exc: BaseException) -> str:
    """A reader's error in at most :data:`_SHOWN_NAME` characters, without a path."""
    words = (exc.strerror or type(exc).__name__) if isinstance(exc, OSError) else str(exc)
    return words if len(words) <= _SHOWN_NAME else words[:_SHOWN_NAME] + "…"


def _shown(name: str) -> str:
    """A member name as errors show it: bounded, so that a hostile name cannot make the
    error itself large."""
    return repr(name if len(name) <= _SHOWN_NAME else name[:_SHOWN_NAME] + "…")


class _HeaderTooLarge(ArchiveError):
    pass


class _BoundedTarInfo(tarfile.TarInfo):
    """A ``TarInfo`` that refuses an extended header larger than :data:`MAX_HEADER_BYTES`
    before ``tarfile`` reads it."""

    _EXTENDED = (
        tarfile.GNUTYPE_LONGNAME,
        tarfile.GNUTYPE_LONGLINK,
        tarfile.XHDTYPE,
        tarfile.XGLTYPE,
        tarfile.SOLARIS_XHDTYPE,
    )

    def _proc_member(self, tarfile: tarfile.TarFile) -> tarfile.TarInfo:  # type: ignore[override]
        if self.type in self._EXTENDED and self.size > MAX_HEADER_BYTES:
            kind = "long-name" if self.type in (b"L", b"K") else "pax"
            raise _HeaderTooLarge(
                f"a {kind} header declares {self.size} bytes, over the "
                f"{MAX_HEADER_BYTES}-byte cap on a tar header"
            )
        return super()._proc_member(tarfile)  # type: ignore[misc]


class _Budget:
    def __init__(self, limits: ArchiveLimits, archive: Path) -> None:
        self.limits = limits
        self.archive = archive
        self.total = 0
        self.members = 0

    def count_member(self, name: str) -> None:
        self.members += 1
        if self.members > self.limits.max_members:
            raise ArchiveError(
                f"{self.archive.name}: more than {self.limits.max_members} members "
                f"(at {_shown(name)})"
            )

    def copy(self, src: BinaryIO, dst_path: Path, name: str) -> None:
        written = 0
        with dst_path.open("xb") as dst:
            while chunk := src.read(_CHUNK):
                written += len(chunk)
                self.total += len(chunk)
                if written > self.limits.max_file_bytes:
                    raise ArchiveError(
                        f"{self.archive.name}: member {_shown(name)} unpacks to more than "
                        f"{self.limits.max_file_bytes} bytes"
                    )
                if self.total > self.limits.max_total_bytes:
                    raise ArchiveError(
                        f"{self.archive.name}: unpacks to more than "
                        f"{self.limits.max_total_bytes} bytes in all (at {_shown(name)})"
                    )
                dst.write(chunk)


def _target_for(dest: Path, rel: PurePosixPath, archive: Path, name: str) -> Path:
    target = dest.joinpath(*rel.parts)
    # Belt and braces: a folder created earlier cannot be a link (we never make links),
    # but resolve anyway so that no future change can write outside `dest`.
    if not target.resolve().is_relative_to(dest.resolve()):
        raise ArchiveError(f"{archive.name}: member {_shown(name)} resolves outside the target")
    return target


def _unpack_tar(archive: Path, dest: Path, budget: _Budget) -> None:
    try:
        _read_tar(archive, dest, budget)
    except _HeaderTooLarge as exc:
        raise ArchiveError(f"{archive.name}: {exc}") from None


def _read_tar(archive: Path, dest: Path, budget: _Budget) -> None:
    try:
        tf = tarfile.open(archive, mode="r:*", tarinfo=_BoundedTarInfo)  # noqa: SIM115 - closed by the `with` below
    except (tarfile.TarError, OSError, EOFError) as exc:
        raise ArchiveError(f"{archive.name}: not a readable tar archive ({_words(exc)})") from exc
    with tf:
        name: str | None = None
        try:
            for member in tf:
                name = member.name
                budget.count_member(member.name)
                rel = _safe_relative(member.name, archive, member.isdir())
                if rel is None:
                    continue
                if member.issym() or member.islnk():
                    raise ArchiveError(f"{archive.name}: member {_shown(member.name)} is a link")
                if member.isdev() or member.isfifo() or not (member.isfile() or member.isdir()):
                    raise ArchiveError(
                        f"{archive.name}: member {_shown(member.name)} is not a regular file "
                        "or folder"
                    )
                target = _target_for(dest, rel, archive, member.name)
                if member.isdir():
                    target.mkdir(parents=True, exist_ok=True)
                    continue
                target.parent.mkdir(parents=True, exist_ok=True)
                src = tf.extractfile(member)
                if src is None:
                    raise ArchiveError(f"{archive.name}: member {_shown(member.name)} has no data")
                with src:
                    budget.copy(src, target, member.name)
        except (tarfile.TarError, EOFError, OSError, zlib.error) as exc:
            raise _failure(archive, "tar", name, exc) from exc


def _unpack_zip(archive: Path, dest: Path, budget: _Budget) -> None:
    try:
        zf = zipfile.ZipFile(archive)
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise ArchiveError(f"{archive.name}: not a readable zip archive ({_words(exc)})") from exc
    with zf:
        name: str | None = None
        try:
            for info in zf.infolist():
                name = info.filename
                budget.count_member(info.filename)
                rel = _safe_relative(info.filename, archive, info.is_dir())
                if rel is None:
                    continue
                mode = info.external_attr >> 16
                if stat.S_ISLNK(mode):
                    raise ArchiveError(f"{archive.name}: member {_shown(info.filename)} is a link")
                # Writers often leave the file-type bits unset (plain files then).
                ftype = stat.S_IFMT(mode)
                if ftype and ftype not in (stat.S_IFREG, stat.S_IFDIR):
                    raise ArchiveError(
                        f"{archive.name}: member {_shown(info.filename)} is not a regular "
                        "file or folder"
                    )
                target = _target_for(dest, rel, archive, info.filename)
                if info.is_dir():
                    target.mkdir(parents=True, exist_ok=True)
                    continue
                if info.file_size > budget.limits.max_file_bytes:
                    raise ArchiveError(
                        f"{archive.name}: member {_shown(info.filename)} declares {info.file_size} "
                        f"bytes, over the {budget.limits.max_file_bytes}-byte cap"
                    )
                target.parent.mkdir(parents=True, exist_ok=True)
                with zf.open(info) as src:
                    budget.copy(src, target, info.filename)
        except (zipfile.BadZipFile, EOFError, OSError, zlib.error, NotImplementedError) as exc:
            raise _failure(archive, "zip", name, exc) from exc


def unpack_archive(archive: Path, dest: Path, limits: ArchiveLimits | None = None) -> Path:
    """Unpack ``archive`` into the empty or new folder ``dest`` and return the log root.

    The log root is ``dest`` when ``manifest.json`` sits at the archive root, or the single
    top-level folder that holds it. On any error ``dest`` is removed again, so a refused
    archive leaves nothing behind.
    """
    return unpack_safely(archive, dest, limits, lambda d: find_log_root(d, Path(archive).name))


def unpack_safely(
    archive: Path,
    dest: Path,
    limits: ArchiveLimits | None = None,
    check: Callable[[Path], Path] | None = None,
) -> Path:
    """Unpack any tar or zip ``archive`` into the empty or new folder ``dest`` under
    ``limits`` (no path escapes, links or devices); ``check`` may inspect the result and
    return the folder that matters. On any error ``dest`` is left empty or removed."""
    limits = limits or ArchiveLimits()
    archive = Path(archive)
    dest = Path(dest)
    created = not dest.exists()
    dest.mkdir(parents=True, exist_ok=True)
    if any(dest.iterdir()):
        raise ArchiveError(f"{dest}: target folder is not empty")
    budget = _Budget(limits, archive)
    try:
        if zipfile.is_zipfile(archive):
            _unpack_zip(archive, dest, budget)
        else:
            _unpack_tar(archive, dest, budget)
        return check(dest) if check is not None else dest
    except BaseException:
        if created:
            shutil.rmtree(dest, ignore_errors=True)
        else:
            for child in dest.iterdir():
                if child.is_dir() and not child.is_symlink():
                    shutil.rmtree(child, ignore_errors=True)
                else:
                    child.unlink(missing_ok=True)
        raise


def find_log_root(folder: Path, label: str) -> Path:
    """``folder`` itself, or its single top-level subfolder, whichever holds manifest.json."""
    if (folder / "manifest.json").is_file():
        return folder
    entries = [p for p in folder.iterdir() if not p.name.startswith(".")]
    if len(entries) == 1 and entries[0].is_dir() and (entries[0] / "manifest.json").is_file():
        return entries[0]
    raise ArchiveError(
        f"{label}: manifest.json is neither at the archive root nor inside a single "
        "top-level folder"
    )


def pack_directory(folder: Path, archive: Path) -> Path:
    """Write ``folder`` as an archive whose kind follows the suffix of ``archive``."""
    folder = Path(folder)
    archive = Path(archive)
    name = archive.name.lower()
    if name.endswith(".zip"):
        with zipfile.ZipFile(archive, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for path in sorted(folder.rglob("*")):
                if path.is_file():
                    zf.write(path, path.relative_to(folder).as_posix())
        return archive
    mode = "w:gz" if name.endswith((".tar.gz", ".tgz")) else "w"
    if not name.endswith(ARCHIVE_SUFFIXES):
        raise ArchiveError(
            f"{archive.name}: unknown archive suffix (use {', '.join(ARCHIVE_SUFFIXES)})"
        )
    with tarfile.open(archive, mode) as tf:
        for path in sorted(folder.rglob("*")):
            if path.is_file():
                tf.add(path, arcname=path.relative_to(folder).as_posix(), recursive=False)
    return archive
