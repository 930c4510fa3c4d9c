"""`ocrirl extend`: the recovered reward at state-action pairs no demonstration visited."""

from __future__ import annotations

from typing import Annotated, Literal

import typer

from ocrirl_cli.common import Force, InPath, OutPath, handles_errors, make_params, run_stage, summary_table
from schemas.artifact import Artifact
from stages.pipeline import env_from_demos, extend_four_rooms


def extend_stage(
    source: str | Artifact, *, out: str, force: bool, method: str, k: int, sigma_s: float, sigma_a: float
) -> Artifact:
    params = make_params("extend", method=method, k=k, sigma_s=sigma_s, sigma_a=sigma_a)

    def compute(art: Artifact, progress) -> tuple[dict, dict]:
        env = env_from_demos(art["demos"].info)
        n_options = art["phase1"].info["policy"]["n_options"]
        return extend_four_rooms(
            env,
            art["phase1"].arrays,
            art["select"]["reward"],
            n_options=n_options,
            method=method,
            k=k,
            sigma_s=sigma_s,
            sigma_a=sigma_a,
        )

    return run_stage("extend", source=source, out=out, force=force, params=params, compute=compute)


def show(art: Artifact, out: str) -> None:
    i = art["extend"].info
    r = art["extend"]["reward"]
    summary_table(
        "extend",
        [
            ("method", i["method"]),
            ("visited (w, s, a)", i["visited"]),
            ("filled (w, s, a)", i["filled"]),
            ("merged reward range", f"[{r.min():.4g}, {r.max():.4g}]"),
            ("written", out),
        ],
    )


@handles_errors
def command(
    source: InPath = "reward.h5",
    out: OutPath = "model.h5",
    method: Annotated[
        Literal["zero", "knn"],
        typer.Option(
            help="zero: unvisited (w, s, a) get "
            "reward 0; knn: Gaussian-kernel k-NN over grid coordinates and "
            "action within each option."
        ),
    ] = "zero",
    k: Annotated[int, typer.Option("--k", help="Neighbours of the kernel k-NN.", min=1)] = 4,
    sigma_s: Annotated[float, typer.Option(help="Kernel width in state coordinates (cells).")] = 1.0,
    sigma_a: Annotated[float, typer.Option(help="Kernel width in (one-hot) action coordinates.")] = 1.0,
    force: Force = False,
) -> None:
    """The reward at unvisited (option, state, action) and merged over options (paper 6, 7.2).

    Carries the option-wise reward to every (option, state, action) and merges it over options
    with the policy over options.
    """
    show(
        extend_stage(source, out=out, force=force, method=method, k=k, sigma_s=sigma_s, sigma_a=sigma_a), out
    )
