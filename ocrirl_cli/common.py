"""What every subcommand shares: option types, the stage runner, errors and display.

The runner reads and validates the input artifact, refuses an existing output without `--force`
before any work, times the stage function, records its parameters, upstream digests, seed and
wall time, and writes the grown artifact atomically. Known failures (`UserError`) become a
one-line message on stderr and exit code 1; `--debug` or OCRIRL_DEBUG=1 shows the traceback.
"""

from __future__ import annotations

import functools
import os
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any, Literal

import typer
from pydantic import BaseModel, TypeAdapter, ValidationError
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from schemas.artifact import Artifact, Group, check_output, read_artifact, validate_datasets, write_artifact
from schemas.models import META, NEEDS, PARAMS
from stages import __version__
from stages.common.errors import UserError
from stages.common.parallel import usable_cores

console = Console(stderr=True)


class State:
    debug: bool = bool(os.environ.get("OCRIRL_DEBUG"))
    progress: bool = True


InPath = Annotated[str, typer.Option("--in", "-i", help="Input artifact (HDF5); '-' reads standard input.")]
OutPath = Annotated[
    str, typer.Option("--out", "-o", help="Output artifact (HDF5); '-' writes standard output.")
]
Force = Annotated[bool, typer.Option("--force", "-f", help="Overwrite an existing output.")]
Seed = Annotated[int, typer.Option("--seed", help="Seed of the one random generator of this stage.", min=0)]


CORES = usable_cores()
Jobs = Annotated[
    int,
    typer.Option(
        help="Processes for the independent runs (four rooms: one per reward and weight; car: one "
        "per run; evaluate --env on continuous states: one per run and reward); default: this "
        "machine's cores. The results do not depend on it.",
        min=1,
    ),
]
Fqi = Annotated[  # `run` and `reproduce` (evaluate explains each choice in its own help)
    Literal["refit", "regrow", "random-trees"],
    typer.Option(
        help="How FQI grows its trees (see `ocrirl evaluate --help`); refit: the reference, 4x slower."
    ),
]
Cluster = Annotated[
    str | None,
    typer.Option(
        "--cluster",
        help="Address of a Dask scheduler (e.g. tcp://HOST:8786): the independent runs go to its "
        "workers instead of local processes, with the same results (pip install 'ocrirl[cluster]'; "
        "docs/cluster.md).",
    ),
]


def physical_memory() -> float | None:
    """This machine's physical memory in bytes, or None when it cannot be read."""
    try:
        return float(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def refuse_above_memory(estimate: float, what: str, option: str) -> None:
    """A usage error, before any work, when `estimate` bytes (a lower bound of what `what` needs)
    exceed the machine's physical memory."""
    have = physical_memory() or 8.0 * 2**30
    if estimate > have:
        raise typer.BadParameter(
            f"{what} needs at least {estimate / 2**30:,.1f} GiB, this machine has {have / 2**30:.1f} GiB",
            param_hint=option,
        )


def default_memory_limit() -> float:
    """60% of this machine's physical memory, in bytes (the dense path's default budget; 8 GiB
    when the memory cannot be read)."""
    have = physical_memory()
    return 0.6 * have if have is not None else 8.0 * 2**30


def memory_budget(max_memory: float | None) -> float:
    """--max-memory in bytes: the given GiB, else `default_memory_limit`."""
    return max_memory * 2**30 if max_memory is not None else default_memory_limit()


def check_memory(need: float, max_memory: float | None, what: str, fix: str) -> None:
    """Refuse, before any large allocation, a stage whose estimated peak `need` (bytes) exceeds the
    budget: one line (a UserError) naming what needs it and the options that fit."""
    budget = memory_budget(max_memory)
    if need > budget:
        raise UserError(
            f"{what} needs about {need / 2**30:.3g} GiB, more than --max-memory {budget / 2**30:.3g} GiB: "
            f"{fix} or a larger --max-memory"
        )


MaxMemory = Annotated[
    float | None,
    typer.Option(
        help="Memory budget in GiB (default: 60% of this machine's): a stage whose estimated peak "
        "is larger is refused before any large allocation.",
        min=0,
    ),
]


EXIT_INTERNAL = 3  # an exception that is not a known input error (docs: README, exit codes)


def handles_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Turn a UserError into one line on stderr and exit code 1, an interruption (Ctrl-C or
    SIGTERM) into exit code 130, and any other exception into one line and exit code 3 with the
    hint to rerun with --debug (tracebacks only with --debug). Usage errors stay click's (2)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except UserError as exc:
            if State.debug:
                raise
            console.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
            raise typer.Exit(1) from None
        except KeyboardInterrupt:
            console.print("[bold red]interrupted[/]: nothing was written")
            raise typer.Exit(130) from None
        except Exception as exc:
            # usage errors and exits belong to click (typer vendors its own copy of click)
            if State.debug or type(exc).__module__.split(".")[0] in ("click", "typer"):
                raise
            first = (str(exc).strip().splitlines() or [""])[0]
            console.print(
                f"[bold red]internal error[/] ({type(exc).__name__}: {first}); nothing was written. "
                "Rerun with --debug for the traceback and report it.",
                highlight=False,
                soft_wrap=True,
            )
            raise typer.Exit(EXIT_INTERNAL) from None

    return wrapper


def make_params(stage: str, **values: Any) -> BaseModel:
    """Validate a stage's parameters with its pydantic model; a bad value is a usage error."""
    try:
        return TypeAdapter(PARAMS[stage]).validate_python(values)
    except ValidationError as exc:
        first = exc.errors()[0]
        name = "--" + str(first["loc"][-1]).replace("_", "-")
        raise typer.BadParameter(f"{name}: {first['msg']}") from None


@contextmanager
def stage_progress(description: str) -> Iterator[Callable[..., None]]:
    """A progress bar on stderr, `update(fraction, done="")`: the bar, what is done (e.g. '3/10
    runs'), the time elapsed and the time left (from the pace so far). When stderr is not a
    terminal (a log, a pipeline), plain lines instead: one when the stage starts, one each time it
    passes a tenth of its work or 30 s after the last line (with what is done and the time
    left), one when it ends. Nothing with --no-progress."""
    if State.progress and not sys.stderr.isatty():
        yield from _progress_lines(description)
        return
    enabled = State.progress
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>3.0f}%"),
        TextColumn("{task.fields[done]}"),
        TimeElapsedColumn(),
        TextColumn("left"),
        TimeRemainingColumn(),
        console=console,
        disable=not enabled,
        transient=False,
    ) as progress:
        task = progress.add_task(description, total=1.0, done="")

        def update(fraction: float, done: str = "") -> None:
            fields = {"done": done} if done else {}  # the last one stays to the end
            progress.update(task, completed=min(max(fraction, 0.0), 1.0), **fields)

        yield update
        update(1.0)


def _progress_lines(description: str) -> Iterator[Callable[..., None]]:
    start = last_time = time.perf_counter()
    last_tenth = 0  # tenths of the work reported so far

    def line(text: str) -> None:
        print(f"{description}: {text} ({time.perf_counter() - start:.0f} s)", file=sys.stderr, flush=True)

    def update(fraction: float, done: str = "") -> None:
        nonlocal last_time, last_tenth
        fraction = min(max(fraction, 0.0), 1.0)
        tenth, now = int(10 * fraction), time.perf_counter()
        if last_tenth < tenth < 10 or now - last_time >= 30:
            last_tenth, last_time = max(last_tenth, tenth), now
            left = f", about {time_left(now - start, fraction):.0f} s left" if 0 < fraction < 1 else ""
            line(f"{100 * fraction:.0f}%" + (f", {done}" if done else "") + left)

    line("started")
    yield update
    line("done")


def time_left(elapsed: float, fraction: float) -> float:
    """Seconds left if the rest of the work goes at the pace so far (fraction in (0, 1])."""
    return elapsed * (1.0 - fraction) / fraction


def load_input(stage: str, source: str | Artifact, *, out: str, force: bool) -> Artifact:
    """Refuse a bad output first (before any work), then read and validate the input."""
    check_output(out, force=force)
    if isinstance(source, Artifact):
        return source
    return read_artifact(source, needs=NEEDS[stage], stage=stage)


def run_stage(
    stage: str,
    *,
    source: str | Artifact | None,
    out: str,
    force: bool,
    params: BaseModel,
    compute: Callable[[Artifact, Callable[..., None]], tuple[dict, dict]],
    seed: int | None = None,
) -> Artifact:
    """Read, compute, record and write one stage; returns the new artifact."""
    check_output(out, force=force)
    if isinstance(source, Artifact):
        artifact = source
    elif source is None:
        artifact = Artifact()
    else:
        artifact = read_artifact(source, needs=NEEDS[stage], stage=stage)
    start = time.perf_counter()
    with stage_progress(stage) as progress:
        arrays, info = compute(artifact, progress)
    meta = META[stage](
        stage=stage,
        program_version=__version__,
        params=params,
        upstream=artifact.upstream_digests(stage) if stage != "demos" else {},
        seed=seed,
        wall_time=time.perf_counter() - start,
        info=info,
    )
    group = Group(meta=meta, arrays=arrays)
    domain = artifact["demos"].params["domain"] if "demos" in artifact else group.params["domain"]
    validate_datasets(group, stage, f"new /{stage}", domain)
    result = artifact.with_group(stage, group)
    write_artifact(result, out, force=force)
    return result


def summary_table(title: str, rows: list[tuple[str, Any]]) -> None:
    """Print a two-column summary on stderr (stdout stays machine-readable)."""
    table = Table(title=title, show_header=False, title_justify="left")
    table.add_column("quantity", style="bold")
    table.add_column("value")
    for key, value in rows:
        table.add_row(key, fmt(value))
    console.print(table)


def fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def existing_file(path: str | None, *, force: bool, what: str) -> None:
    """Refuse an existing side output (a figure, saved options) without --force."""
    if path is None:
        return
    p = Path(path)
    if p.exists() and not force:
        raise UserError(f"{what} '{path}' exists; pass --force to overwrite it")
    if not p.parent.exists():
        raise UserError(f"folder '{p.parent}' for {what} does not exist")
