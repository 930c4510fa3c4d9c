"""`ocrirl run DOMAIN --dir DIR`: every stage with its defaults, each artifact kept in DIR."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import typer

from ocrirl_cli import demos, evaluate, extend, phase1, phase2, select
from ocrirl_cli.common import Force, Seed, console, handles_errors
from stages.errors import UserError

app = typer.Typer(no_args_is_help=True, help="Run the whole pipeline of a domain.")

FILES = ("demos.h5", "phase1.h5", "phase2.h5", "reward.h5", "model.h5", "eval.h5", "eval.png")


@app.command("four-rooms")
@handles_errors
def four_rooms(
    directory: Annotated[
        str, typer.Option("--dir", help="Folder for every artifact and the figure.")
    ] = "four-rooms",
    seed: Seed = 0,
    episodes: Annotated[int, typer.Option(help="Demonstrations.", min=1)] = 50,
    fit_expert: Annotated[
        bool,
        typer.Option(
            "--fit-expert/--own-expert",
            help="Phase 1 on a fitted expert "
            "(linear in --policy-features, k << n: an informative null space) "
            "or on the expert's own tabular parameters.",
        ),
    ] = True,
    policy_features: Annotated[
        phase1.Features, typer.Option(help="State features of the fitted expert.")
    ] = "rooms-xy",
    rank_tol: Annotated[float, typer.Option(help="Phase 1 rank tolerance.", min=0, max=1)] = 1e-10,
    shaping: Annotated[Literal["paper", "exact"], typer.Option(help="Phase 2 shaping.")] = "paper",
    runs: Annotated[int, typer.Option(help="SARSA runs per reward.", min=1)] = 20,
    eval_episodes: Annotated[int, typer.Option(help="SARSA episodes per run.", min=1)] = 200,
    force: Force = False,
) -> None:
    """The paper's four-rooms experiment: demos, phase1, phase2, select, extend, evaluate."""
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise UserError(f"'{directory}' exists and is not a folder")
    d.mkdir(parents=True, exist_ok=True)
    clash = [name for name in FILES if (d / name).exists()]
    if clash and not force:
        raise UserError(f"'{directory}' already holds {', '.join(clash)}; pass --force to overwrite them")
    path = {name: str(d / name) for name in FILES}
    art = demos.four_rooms_demos(
        out=path["demos.h5"],
        episodes=episodes,
        seed=seed,
        max_steps=1000,
        learn=False,
        oc_episodes=1000,
        save_options_to=None,
        force=force,
    )
    demos.show(art, path["demos.h5"])
    art = phase1.phase1_stage(
        art,
        out=path["phase1.h5"],
        force=force,
        rank_tol=rank_tol,
        fit_expert=fit_expert,
        policy_features=policy_features if fit_expert else None,
        l2=1e-3,
    )
    phase1.show(art, path["phase1.h5"])
    art = phase2.phase2_stage(art, out=path["phase2.h5"], force=force, shaping=shaping, range_tol=1e-10)
    phase2.show(art, path["phase2.h5"])
    art = select.select_stage(
        art,
        out=path["reward.h5"],
        force=force,
        baseline="weighted",
        definiteness="dominant",
        hessian="both",
        definiteness_tol=1e-6,
        lambda_theta=None,
        lambda_vartheta=None,
    )
    select.show(art, path["reward.h5"], features=6)
    art = extend.extend_stage(
        art, out=path["model.h5"], force=force, method="zero", k=4, sigma_s=1.0, sigma_a=1.0
    )
    extend.show(art, path["model.h5"])
    art = evaluate.evaluate_stage(
        art,
        out=path["eval.h5"],
        force=force,
        runs=runs,
        episodes=eval_episodes,
        alpha=0.5,
        temperature=0.1,
        gamma=0.99,
        max_steps=1000,
        seed=seed,
        plot=path["eval.png"],
    )
    evaluate.show(art, path["eval.h5"], path["eval.png"])
    console.print(f"[bold green]done[/]: artifacts in {directory}/ (inspect with `ocrirl inspect`)")
