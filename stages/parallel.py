"""Process-level parallelism for independent runs (`--jobs`).

`parallel_map(fn, tasks, jobs)` yields `fn(task)` in task order, in `jobs` worker processes (or in
this process for jobs = 1). Every task carries its own seed stream, so the results do not depend
on the number of processes.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from typing import Any


def parallel_map(fn: Callable[[Any], Any], tasks: Iterable[Any], *, jobs: int) -> Iterator[Any]:
    tasks = list(tasks)
    if jobs <= 1 or len(tasks) <= 1:
        yield from map(fn, tasks)
        return
    context = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else None
    with ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), mp_context=context) as pool:
        yield from pool.map(fn, tasks)
