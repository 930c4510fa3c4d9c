"""Process-level parallelism for independent runs (`--jobs`).

`parallel_map(fn, tasks, jobs)` yields `fn(task)` in task order, in `jobs` worker processes (or in
this process for jobs = 1). Every task carries its own seed stream, so the results do not depend
on the number of processes. On Linux a worker is killed when the process that started it dies
(prctl PR_SET_PDEATHSIG), so a killed run leaves no orphaned workers behind.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from typing import Any


def parallel_map(fn: Callable[[Any], Any], tasks: Iterable[Any], *, jobs: int) -> Iterator[Any]:
    tasks = list(tasks)
    if jobs <= 1 or len(tasks) <= 1:
        yield from map(fn, tasks)
        return
    context = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else None
    with ProcessPoolExecutor(
        max_workers=min(jobs, len(tasks)),
        mp_context=context,
        initializer=_die_with_parent,
        initargs=(os.getpid(),),
    ) as pool:
        yield from pool.map(fn, tasks)


PR_SET_PDEATHSIG = 1


def _die_with_parent(parent: int) -> None:
    """Ask the kernel to kill this worker when its parent dies (Linux; elsewhere nothing)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # the parent died before the request
        os._exit(1)
