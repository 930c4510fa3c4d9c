"""`ocrirl extend`: the recovered reward at state-action pairs no demonstration visited."""

from __future__ import annotations

from typing import Annotated, Literal

import typer

from ocrirl_cli.common import (
    Force,
    InPath,
    OutPath,
    handles_errors,
    load_input,
    make_params,
    run_stage,
    summary_table,
)
from schemas.artifact import Artifact
from stages.pipeline import demos_from, env_from_demos, extend_four_rooms
from stages.pipeline_car import extend_car

DEFAULTS = {  # (method, k, sigma_s, sigma_a) of each domain
    "four-rooms": ("zero", 4, 1.0, 1.0),
    "car-on-hill": ("knn", 10, 0.05, 0.25),
}


def extend_stage(
    source: str | Artifact,
    *,
    out: str,
    force: bool,
    method: str | None,
    k: int | None,
    sigma_s: float | None,
    sigma_a: float | None,
) -> Artifact:
    artifact = load_input("extend", source, out=out, force=force)
    domain = artifact["demos"].params["domain"]
    d_method, d_k, d_s, d_a = DEFAULTS[domain]
    method, k = method or d_method, k or d_k
    sigma_s, sigma_a = sigma_s or d_s, sigma_a or d_a
    if domain == "car-on-hill" and method != "knn":
        raise typer.BadParameter("--method: car on the hill extends by kernel k-NN only (knn)")
    params = make_params("extend", method=method, k=k, sigma_s=sigma_s, sigma_a=sigma_a)

    def compute(art: Artifact, progress) -> tuple[dict, dict]:
        if domain == "car-on-hill":
            return extend_car(
                demos_from(art["demos"].arrays),
                art["select"]["reward"],
                k=k,
                sigma_s=sigma_s,
                sigma_a=sigma_a,
            )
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

    return run_stage("extend", source=artifact, out=out, force=force, params=params, compute=compute)


def show(art: Artifact, out: str) -> None:
    g = art["extend"]
    i = g.info
    if "values" in g.arrays:
        rows = [
            ("method", "kernel k-NN"),
            ("support points", i["n_support"]),
            ("k", i["k"]),
            ("sigma_S / sigma_A (scaled units)", f"{i['sigma_s']:g} / {i['sigma_a']:g}"),
        ]
    else:
        rows = [
            ("method", i["method"]),
            ("visited (w, s, a)", i["visited"]),
            ("filled (w, s, a)", i["filled"]),
        ]
    r = g["values"] if "values" in g.arrays else g["reward"]
    summary_table("extend", [*rows, ("reward range", f"[{r.min():.4g}, {r.max():.4g}]"), ("written", out)])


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
    ] = None,
    k: Annotated[
        int | None, typer.Option("--k", help="Neighbours of the kernel k-NN (default 4 / 10).", min=1)
    ] = None,
    sigma_s: Annotated[
        float | None,
        typer.Option(
            help="Kernel width in state coordinates: grid cells (default 1) or per-dimension "
            "scaled units (default 0.05).",
            min=0,
        ),
    ] = None,
    sigma_a: Annotated[
        float | None,
        typer.Option(
            help="Kernel width in action coordinates: one-hot (default 1) or scaled to [-1, 1] "
            "(default 0.25).",
            min=0,
        ),
    ] = None,
    force: Force = False,
) -> None:
    """The reward at unvisited (option, state, action) and merged over options (paper 6, 7.2).

    Carries the option-wise reward to every (option, state, action) and merges it over options
    with the policy over options.
    """
    show(
        extend_stage(source, out=out, force=force, method=method, k=k, sigma_s=sigma_s, sigma_a=sigma_a), out
    )
