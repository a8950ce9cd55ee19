"""Reading and checking the files a drive log's frames name: images, masks, point clouds."""

from __future__ import annotations

import warnings
from pathlib import Path, PurePosixPath

import numpy as np
from PIL import Image

# The spec caps cameras at 8192 x 8192; anything bigger in a header is refused before decoding.
MAX_PIXELS = 8192 * 8192
Image.MAX_IMAGE_PIXELS = MAX_PIXELS
MAX_POINTS_BYTES = 1 << 30


class MediaError(ValueError):
    """A frame's file that breaks the spec; the message says how (the caller names the file)."""


def safe_member_path(sensor_dir: Path, cell: str) -> Path:
    """The file a frames.csv cell names, refused when it could leave the sensor folder."""
    if not cell:
        raise MediaError("empty path")
    pure = PurePosixPath(cell.replace("\\", "/"))
    if pure.is_absolute() or (len(cell) > 1 and cell[1] == ":"):
        raise MediaError(f"path {cell!r} is absolute; paths are relative to the sensor folder")
    if any(p == ".." for p in pure.parts):
        raise MediaError(f"path {cell!r} leaves the sensor folder")
    path = sensor_dir.joinpath(*pure.parts)
    if path.is_symlink():
        raise MediaError(f"path {cell!r} is a symbolic link")
    if not path.is_file():
        raise MediaError(f"file {cell!r} is missing")
    if not path.resolve().is_relative_to(sensor_dir.resolve()):
        raise MediaError(f"path {cell!r} resolves outside the sensor folder")
    return path


def _open_image(path: Path) -> Image.Image:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            im = Image.open(path)
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as exc:
        raise MediaError(f"image header claims too many pixels ({exc})") from exc
    except (OSError, SyntaxError, ValueError) as exc:
        raise MediaError(f"not a readable image ({exc})") from exc
    return im


def check_image(path: Path, width: int, height: int, decode: bool = True) -> None:
    """Raise unless ``path`` is an 8-bit RGB or grayscale PNG/JPEG of ``width`` x ``height``."""
    with _open_image(path) as im:
        if im.format not in ("PNG", "JPEG"):
            raise MediaError(f"image format is {im.format}, expected PNG or JPEG")
        if im.mode not in ("RGB", "L"):
            raise MediaError(f"image mode is {im.mode}, expected 8-bit RGB or grayscale")
        if im.size != (width, height):
            raise MediaError(
                f"image is {im.size[0]}x{im.size[1]}, the manifest says {width}x{height}"
            )
        if decode:
            try:
                im.load()
            except (OSError, SyntaxError, ValueError) as exc:
                raise MediaError(f"image data is truncated or corrupt ({exc})") from exc


def load_image(path: Path, width: int, height: int) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB; grayscale is repeated over the channels."""
    with _open_image(path) as im:
        if im.size != (width, height):
            raise MediaError(f"image is {im.size[0]}x{im.size[1]}, expected {width}x{height}")
        if im.mode not in ("RGB", "L"):
            raise MediaError(f"image mode is {im.mode}, expected 8-bit RGB or grayscale")
        return np.asarray(im.convert("RGB"), dtype=np.uint8)


def check_mask(path: Path, width: int, height: int, decode: bool = True) -> None:
    with _open_image(path) as im:
        if im.format != "PNG":
            raise MediaError(f"mask format is {im.format}, expected PNG")
        if im.mode not in ("L", "1"):
            raise MediaError(f"mask mode is {im.mode}, expected 8-bit single channel")
        if im.size != (width, height):
            raise MediaError(f"mask is {im.size[0]}x{im.size[1]}, the image is {width}x{height}")
        if decode:
            try:
                im.load()
            except (OSError, SyntaxError, ValueError) as exc:
                raise MediaError(f"mask data is truncated or corrupt ({exc})") from exc


def load_mask(path: Path, width: int, height: int) -> np.ndarray:
    """``(H, W)`` bool, True where the pixel must be ignored."""
    with _open_image(path) as im:
        if im.size != (width, height):
            raise MediaError(f"mask is {im.size[0]}x{im.size[1]}, expected {width}x{height}")
        return np.asarray(im.convert("L"), dtype=np.uint8) > 0


def load_points(path: Path) -> np.ndarray:
    """``(N, 4)`` float32 ``[x, y, z, intensity]`` in the LiDAR frame, bad points dropped.

    ``.npy`` is read with pickling disabled; ``.bin`` is KITTI's float32 N x 4. Points that
    are NaN, infinite or at the origin are dropped, as the spec says. Intensity is 0 for
    ``(N, 3)`` files.
    """
    size = path.stat().st_size
    if size > MAX_POINTS_BYTES:
        raise MediaError(f"point file is {size} bytes, over the {MAX_POINTS_BYTES}-byte cap")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except ValueError as exc:
            raise MediaError(
                f"not a plain .npy array (pickled objects are refused: {exc})"
            ) from exc
        except (OSError, EOFError) as exc:
            raise MediaError(f"not a readable .npy file ({exc})") from exc
        if not isinstance(arr, np.ndarray):
            raise MediaError("not a single .npy array")
        if arr.dtype != np.float32:
            raise MediaError(f"points dtype is {arr.dtype}, expected float32")
        if arr.ndim != 2 or arr.shape[1] not in (3, 4):
            raise MediaError(f"points shape is {arr.shape}, expected (N, 3) or (N, 4)")
        if arr.shape[1] == 3:
            arr = np.concatenate([arr, np.zeros((arr.shape[0], 1), np.float32)], axis=1)
    elif suffix == ".bin":
        if size % 16:
            raise MediaError(f"{size} bytes is not a whole number of float32 x 4 points")
        arr = np.fromfile(path, dtype="<f4").reshape(-1, 4)
    else:
        raise MediaError(f"points file suffix {path.suffix!r}, expected .npy or .bin")
    finite = np.isfinite(arr).all(axis=1)
    nonzero = np.any(arr[:, :3] != 0.0, axis=1)
    return np.ascontiguousarray(arr[finite & nonzero], dtype=np.float32)
