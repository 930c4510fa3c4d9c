"""`ocrirl inspect FILE`: groups, parameters, shapes and headline figures at a glance."""

from __future__ import annotations

import json
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from ocrirl_cli.common import handles_errors
from schemas.artifact import Artifact, dtype_and_shape, read_artifact, verify_digests

HEADLINES = {
    "demos": ("n_trajectories", "n_steps", "mean_length", "absorbed"),
    "phase1": ("expert_source", "n_points", "n_theta", "n_vartheta", "rank", "p", "pinned", "path"),
    "phase2": ("shaping", "p", "p2", "dropped"),
    "select": ("p2", "kept", "flipped", "reward_min", "reward_max"),
    "extend": ("method", "completion", "visited", "filled", "support_radius", "support_share", "ranking"),
    "evaluate": ("labels", "final_mean_return", "area_under_curve", "final_grid_return", "contrasts"),
}


def describe(art: Artifact) -> dict:
    """A JSON-able description of every group."""
    out = {}
    for stage, g in art.groups.items():
        out[stage] = {
            "program_version": g.meta.program_version,
            "seed": g.meta.seed,
            "wall_time": round(g.meta.wall_time, 3),
            "params": g.params,
            "headline": {key: g.info.get(key) for key in HEADLINES[stage] if key in g.info},
            "datasets": {
                key: [str(dtype), list(shape)]
                for key in sorted(g.arrays)
                for dtype, shape in [dtype_and_shape(g.arrays, key)]
            },
            "upstream": g.meta.upstream,
        }
    return out


@handles_errors
def command(
    path: Annotated[str, typer.Argument(help="An ocrirl artifact (HDF5), or '-' for standard input.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print a JSON description to stdout.")] = False,
    verify: Annotated[
        bool,
        typer.Option(
            "--verify",
            help="Check every group's content against its digest and every upstream link "
            "(stages check the groups they use on their own).",
        ),
    ] = False,
) -> None:
    """What an artifact holds: its groups, parameters, dataset shapes and headline figures."""
    art = read_artifact(path)
    if verify:
        verify_digests(art)
    description = describe(art)
    if as_json:
        typer.echo(json.dumps(description, indent=2, default=str))
        return
    console = Console()
    console.print(f"[bold]{path}[/]: groups {', '.join('/' + s for s in art.groups) or '(none)'}")
    if verify:
        console.print("verified: every group matches its digest and its upstream links")
    for stage, d in description.items():
        table = Table(
            title=f"/{stage}  (ocrirl {d['program_version']}, {d['wall_time']} s"
            + (f", seed {d['seed']})" if d["seed"] is not None else ")"),
            title_justify="left",
            show_header=False,
        )
        table.add_column("key", style="bold")
        table.add_column("value")
        for key, value in d["params"].items():  # the stored parameter names, not always flag names
            table.add_row(f"params.{key}", str(value))
        for key, value in d["headline"].items():
            table.add_row(key, json.dumps(value) if isinstance(value, dict | list) else str(value))
        table.add_section()
        for key, (dtype, shape) in d["datasets"].items():
            table.add_row(key, f"{dtype} {tuple(shape)}")
        console.print(table)
