"""Bench runs side by side: each in its own spawned process with a share of the cores."""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

T = TypeVar("T")


def threads_per_job(jobs: int) -> int:
    """Torch threads each of ``jobs`` side-by-side runs gets: its share of the cores."""
    return max(1, (os.cpu_count() or 1) // jobs)


def side_by_side(fn: Callable[..., T], calls: Sequence[tuple[Any, ...]], jobs: int) -> Iterator[T]:
    """``fn(*args)`` for each of ``calls``, yielded in their order as each is done.

    With ``jobs`` > 1 they run ``jobs`` at a time, each in a spawned process with
    ``cpu_count // jobs`` torch threads; otherwise one after the other here, lazily, so a
    caller can report each as it ends. The runs are independent: each gives what it would
    alone with that many threads.
    """
    if jobs <= 1:
        for args in calls:
            yield fn(*args)
        return
    threads = threads_per_job(jobs)
    # spawn, not fork: a forked child inherits torch's thread pool in whatever state the
    # parent left it, and CUDA cannot be initialised again after a fork.
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(jobs, mp_context=ctx) as pool:
        futures = [pool.submit(_with_threads, threads, fn, args) for args in calls]
        for f in futures:
            yield f.result()


def _with_threads(threads: int, fn: Callable[..., T], args: tuple[Any, ...]) -> T:
    import torch

    torch.set_num_threads(threads)
    return fn(*args)
