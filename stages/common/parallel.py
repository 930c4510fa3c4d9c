"""Parallelism for independent runs (`--jobs`, `--cluster`).

`parallel_map(fn, tasks, jobs)` yields `fn(task)` in task order, in `jobs` worker processes (or in
this process for jobs = 1). Every task carries its own seed stream, so the results do not depend
on the number of processes. On Linux a worker is killed when the process that started it dies
(prctl PR_SET_PDEATHSIG), so a killed run leaves no orphaned workers behind.

With `cluster=ADDRESS` the tasks go to the workers of a running Dask distributed scheduler
(`dask scheduler`, `dask worker ADDRESS`; the `cluster` extra) instead: the same seed streams,
so the same results as the local run, bit for bit. The tasks travel to the workers pickled (as
they do to local processes), so use only a scheduler you trust; no file of the user is
unpickled.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from stages.common.errors import UserError


def parallel_map(
    fn: Callable[[Any], Any], tasks: Iterable[Any], *, jobs: int, cluster: str | None = None
) -> Iterator[Any]:
    """`fn(task)` for every task, in task order: here (jobs = 1), in `jobs` local processes, or on
    the Dask cluster whose scheduler listens at `cluster` (then `jobs` is not used)."""
    tasks = list(tasks)
    if cluster:
        yield from cluster_map(fn, tasks, cluster)
        return
    if jobs <= 1 or len(tasks) <= 1:
        yield from map(fn, tasks)
        return
    context = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
    started = context.SimpleQueue()  # each worker's pid, put there as it starts (`_start_worker`)
    pool = ProcessPoolExecutor(
        max_workers=min(jobs, len(tasks)),
        mp_context=context,
        initializer=_start_worker,
        initargs=(os.getpid(), started),
    )
    try:
        yield from pool.map(fn, tasks)
    except BaseException:  # Ctrl-C, SIGTERM, an error, or the caller stopped early: stop the workers now
        _terminate_started(started)
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def cluster_map(fn: Callable[[Any], Any], tasks: list[Any], address: str) -> Iterator[Any]:
    """`fn(task)` for every task on the Dask cluster at `address`, yielded in task order."""
    try:
        from distributed import Client
    except ImportError:
        raise UserError(
            "--cluster needs Dask distributed: pip install 'ocrirl[cluster]' (or run without --cluster)"
        ) from None
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise UserError(
            f"cannot reach a Dask scheduler at '{address}' ({type(exc).__name__}): start one with "
            "'dask scheduler' and give its address, e.g. --cluster tcp://HOST:8786"
        ) from None
    with client:
        futures = client.map(fn, tasks, pure=False)
        try:
            for future in futures:
                yield future.result()
        finally:
            client.cancel(futures)


CONNECT_TIMEOUT = "10s"  # how long to wait for the scheduler before giving up


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity; else the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


PR_SET_PDEATHSIG = 1


def _start_worker(parent: int, started: Any) -> None:
    """A local worker's first act: say its pid (to `_terminate_started`) and die with its parent."""
    started.put(os.getpid())
    _die_with_parent(parent)


def _terminate_started(started: Any) -> None:
    """SIGTERM to every worker that said it started (the pool's own list of its processes is private)."""
    while not started.empty():
        try:
            os.kill(started.get(), signal.SIGTERM)
        except ProcessLookupError:  # it had ended already
            pass


def _die_with_parent(parent: int) -> None:
    """Ask the kernel to kill this worker when its parent dies (Linux; elsewhere nothing)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # the parent died before the request
        os._exit(1)
