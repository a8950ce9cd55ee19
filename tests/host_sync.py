"""A checker for host synchronisation: the calls that make a GPU's host wait for it.

Reading a value back (``Tensor.item``, ``float``/``int``/``bool`` of a tensor, ``tolist``) and
operations whose output shape depends on the data (boolean-mask indexing, ``nonzero``,
``masked_select``, ``unique``, one-argument ``where``) make the host wait for the device. On a
CPU nothing waits, but the same calls are there to see: :func:`no_host_sync` records each one
that code of ``package`` makes directly (torch's own, such as a non-fused optimiser reading
its step counter on the host, is torch's) and fails when the block ends. On CUDA,
``torch.cuda.set_sync_debug_mode("error")`` is the device's own check of the same.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch
from torch.overrides import TorchFunctionMode

READS = {"item", "tolist", "__bool__", "__float__", "__int__", "__index__"}
"""Tensor methods that return a host value."""
DATA_SHAPED = {"nonzero", "argwhere", "masked_select", "unique", "unique_consecutive"}
"""Functions whose output shape is read from the data."""

_HERE = str(Path(__file__).resolve())
_TORCH = str(Path(torch.__file__).resolve().parent)
# Where torch dispatches a call on to the mode: the caller is the frame beyond.
_WRAPPERS = tuple(
    f"{_TORCH}/{name}"
    for name in ("overrides.py", "_tensor.py", "functional.py", "_jit_internal.py")
)


class HostSyncError(AssertionError):
    pass


class _Recorder(TorchFunctionMode):
    def __init__(self, root: str) -> None:
        super().__init__()
        self.root = root
        self.calls: list[str] = []

    def __torch_function__(
        self,
        func: Any,
        types: Any,
        args: tuple[Any, ...] = (),
        kwargs: dict[str, Any] | None = None,
    ) -> Any:
        kind = _kind(func, args)
        if kind is not None:
            where = _caller()
            if where is not None and where[0].startswith(self.root):
                file, line, function = where
                self.calls.append(f"{kind} at {Path(file).name}:{line} ({function})")
        return func(*args, **(kwargs or {}))


def _kind(func: Any, args: tuple[Any, ...]) -> str | None:
    name = getattr(func, "__name__", "")
    if name in READS or name in DATA_SHAPED:
        return name
    if name == "where" and len(args) == 1:
        return "where(condition)"
    if name in ("__getitem__", "__setitem__") and len(args) > 1:
        index = args[1] if isinstance(args[1], tuple) else (args[1],)
        if any(isinstance(i, torch.Tensor) and i.dtype == torch.bool for i in index):
            return f"boolean mask in {name}"
    return None


def _caller() -> tuple[str, int, str] | None:
    """The innermost frame outside this module and torch's dispatch wrappers: the code that
    made the call (file, line, function)."""
    frame = sys._getframe(2)
    while frame is not None:
        name = frame.f_code.co_filename
        if name != _HERE and not name.startswith(_WRAPPERS):
            return name, frame.f_lineno, frame.f_code.co_name
        frame = frame.f_back
    return None


@contextmanager
def host_syncs(package: str = "soac") -> Iterator[list[str]]:
    """Record, as ``"KIND at FILE:LINE (FUNCTION)"``, each call that code under ``package``
    (a top-level package's name) makes that synchronises the host with the device."""
    root = str(Path(__import__(package).__file__).resolve().parent)  # type: ignore[arg-type]
    recorder = _Recorder(root)
    with recorder:
        yield recorder.calls


@contextmanager
def no_host_sync(package: str = "soac") -> Iterator[list[str]]:
    """:func:`host_syncs`, failing when the block ends if it recorded any."""
    with host_syncs(package) as calls:
        yield calls
    if calls:
        raise HostSyncError("host synchronisation: " + "; ".join(calls))


def sites(calls: list[str]) -> set[str]:
    """``"KIND in FILE (FUNCTION)"`` of each recorded call: where, without the line."""
    out = set()
    for call in calls:
        kind, _, rest = call.partition(" at ")
        file, _, function = rest.partition(" ")
        out.add(f"{kind} in {file.split(':')[0]} {function}")
    return out
