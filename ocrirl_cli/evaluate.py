"""`ocrirl evaluate`: RL with the recovered reward against the default reward."""

from __future__ import annotations

from typing import Annotated

import typer

from ocrirl_cli.common import (
    Force,
    InPath,
    OutPath,
    Seed,
    existing_file,
    handles_errors,
    make_params,
    run_stage,
    summary_table,
)
from ocrirl_cli.plots import learning_curves_png
from schemas.artifact import Artifact
from stages.pipeline import env_from_demos, evaluate_four_rooms
from stages.sarsa import SarsaConfig


def evaluate_stage(
    source: str | Artifact,
    *,
    out: str,
    force: bool,
    runs: int,
    episodes: int,
    alpha: float,
    temperature: float,
    gamma: float,
    max_steps: int,
    seed: int,
    plot: str | None,
) -> Artifact:
    params = make_params(
        "evaluate",
        runs=runs,
        episodes=episodes,
        alpha=alpha,
        temperature=temperature,
        gamma=gamma,
        max_steps=max_steps,
    )
    existing_file(plot, force=force, what="figure")
    config = SarsaConfig(
        runs=runs, episodes=episodes, alpha=alpha, temperature=temperature, gamma=gamma, max_steps=max_steps
    )

    def compute(art: Artifact, progress) -> tuple[dict, dict]:
        env = env_from_demos(art["demos"].info)
        return evaluate_four_rooms(env, art["extend"]["reward"], config, seed=seed, progress=progress)

    art = run_stage(
        "evaluate", source=source, out=out, force=force, params=params, compute=compute, seed=seed
    )
    if plot is not None:
        g = art["evaluate"]
        learning_curves_png(
            plot,
            mean=g["mean"],
            std=g["std"],
            labels=g.info["labels"],
            runs=runs,
            title=f"four rooms: SARSA, {runs} runs",
        )
    return art


def show(art: Artifact, out: str, plot: str | None) -> None:
    i = art["evaluate"].info
    rows = [(f"{lab}: mean return, last 10% of episodes", v) for lab, v in i["final_mean_return"].items()]
    rows += [(f"{lab}: mean return over all episodes", v) for lab, v in i["area_under_curve"].items()]
    rows += [
        (
            "recovered reward rescaled from",
            f"[{i['rescale']['from_min']:.4g}, {i['rescale']['from_max']:.4g}] to [-1, 0]",
        ),
        ("written", out),
    ]
    if plot:
        rows.append(("figure", plot))
    summary_table("evaluate", rows)


@handles_errors
def command(
    source: InPath = "model.h5",
    out: OutPath = "eval.h5",
    runs: Annotated[int, typer.Option(help="Independent SARSA runs per reward.", min=1)] = 20,
    episodes: Annotated[int, typer.Option(help="Training episodes per run.", min=1)] = 200,
    alpha: Annotated[float, typer.Option(help="SARSA step size.")] = 0.5,
    temperature: Annotated[float, typer.Option(help="Temperature of the Boltzmann policy.")] = 0.1,
    gamma: Annotated[float, typer.Option(help="Discount of the SARSA agent.")] = 0.99,
    max_steps: Annotated[int, typer.Option(help="Step cap per episode.", min=1)] = 1000,
    seed: Seed = 0,
    plot: Annotated[str | None, typer.Option(help="Write the learning curves to this PNG file.")] = None,
    force: Force = False,
) -> None:
    """SARSA learning curves with the recovered reward against the default reward.

    Trains SARSA agents with the default reward and with the recovered merged reward (rescaled to
    the default reward's range [-1, 0]) and records their returns under the default reward.
    """
    art = evaluate_stage(
        source,
        out=out,
        force=force,
        runs=runs,
        episodes=episodes,
        alpha=alpha,
        temperature=temperature,
        gamma=gamma,
        max_steps=max_steps,
        seed=seed,
        plot=plot,
    )
    show(art, out, plot)
