from __future__ import annotations

import os

import torch

from soac.bench.parallel import side_by_side, threads_per_job


def square_and_threads(x: int) -> tuple[int, int]:
    return x * x, torch.get_num_threads()


def test_results_come_in_the_order_of_the_calls_in_processes_or_here() -> None:
    calls = [(3,), (1,), (2,)]
    here = list(side_by_side(square_and_threads, calls, 1))
    assert [r for r, _ in here] == [9, 1, 4]
    assert {t for _, t in here} == {torch.get_num_threads()}
    apart = list(side_by_side(square_and_threads, calls, 2))
    assert [r for r, _ in apart] == [9, 1, 4]
    # Each worker gets its share of the cores, not the parent's thread count.
    assert {t for _, t in apart} == {threads_per_job(2)}
    assert threads_per_job(2) == max(1, (os.cpu_count() or 1) // 2)


def test_one_job_runs_lazily_so_each_result_can_be_reported_as_it_ends() -> None:
    seen: list[int] = []

    def note(x: int) -> int:
        seen.append(x)
        return x

    it = side_by_side(note, [(1,), (2,)], 1)
    assert next(it) == 1 and seen == [1]
