"""`ocrirl run DOMAIN --dir DIR`: every stage with its defaults, each artifact kept in DIR."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import typer

from ocrirl_cli import demos, evaluate, extend, phase1, phase2, select
from ocrirl_cli.common import CORES, Cluster, Force, Fqi, Jobs, Seed, console, handles_errors
from schemas.artifact import Artifact
from stages.common.errors import UserError

app = typer.Typer(no_args_is_help=True, help="Run the whole pipeline of a domain.")

FILES = ("demos.h5", "phase1.h5", "phase2.h5", "reward.h5", "model.h5", "reward.png", "eval.h5", "eval.png")


def shape_and_select(
    art: Artifact, path: dict[str, str], *, force: bool, shaping: str, features_shown: int
) -> Artifact:
    """phase2 and select with their defaults, each shown on stderr."""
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
    select.show(art, path["reward.h5"], features=features_shown)
    return art


def four_rooms_reward(
    d: Path,
    *,
    seed: int,
    episodes: int,
    fit_expert: bool = True,
    policy_features: str = "rooms-xy",
    rank_tol: float = 1e-10,
    shaping: str = "paper",
    force: bool,
    noise: float = 0.0,
    completion: str = "none",
) -> Artifact:
    """demos, phase1, phase2, select and extend of four rooms into folder d; the /extend artifact."""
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
        noise=noise,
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
    art = shape_and_select(art, path, force=force, shaping=shaping, features_shown=6)
    art = extend.extend_stage(
        art,
        out=path["model.h5"],
        force=force,
        completion=completion,
        plot=path["reward.png"],
    )
    extend.show(art, path["model.h5"])
    return art


def car_reward(folder: Path, *, noise: float, seed: int, episodes: int, force: bool) -> Artifact:
    """demos, phase1, phase2, select and extend of car on the hill into folder; the /extend artifact."""
    path = {name: str(folder / name) for name in FILES}
    art = demos.car_demos(
        out=path["demos.h5"],
        episodes=episodes,
        seed=seed,
        max_steps=100,
        noise=noise,
        spread_p=0.1,
        spread_v=0.1,
        learn=False,
        save_experts_to=None,
        rbf_per_dim=5,
        rbf_width=0.5,
        ridge=1e-2,
        l2=1e-3,
        force=force,
    )
    demos.show(art, path["demos.h5"])
    art = phase1.phase1_stage(
        art,
        out=path["phase1.h5"],
        force=force,
        rank_tol=1e-10,
        fit_expert=False,
        policy_features=None,
        l2=1e-3,
        knn=10,
    )
    phase1.show(art, path["phase1.h5"])
    art = shape_and_select(art, path, force=force, shaping="paper", features_shown=0)
    art = extend.extend_stage(
        art,
        out=path["model.h5"],
        force=force,
        plot=path["reward.png"],
    )
    extend.show(art, path["model.h5"])
    return art


def prepare_folder(directory: str, names: list[str], *, force: bool) -> Path:
    """Create the folder; refuse to overwrite the named files in it without --force."""
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise UserError(f"'{directory}' exists and is not a folder")
    clash = [name for name in names if (d / name).exists()]
    if clash and not force:
        raise UserError(f"'{directory}' already holds {', '.join(clash)}; pass --force to overwrite them")
    d.mkdir(parents=True, exist_ok=True)
    return d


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
            "(linear in --policy-features: a smaller class, an informative null space) "
            "or on the expert's own tabular parameters.",
        ),
    ] = True,
    policy_features: Annotated[
        phase1.Features, typer.Option(help="State features of the fitted expert.")
    ] = "rooms-xy",
    rank_tol: Annotated[float, typer.Option(help="Phase 1 rank tolerance.", min=0, max=1)] = 1e-10,
    shaping: Annotated[Literal["paper", "exact"], typer.Option(help="Phase 2 shaping.")] = "paper",
    completion: Annotated[
        Literal["none", "optimal-value"],
        typer.Option("--complete", help="Extend: shape the merged reward by its own optimal value."),
    ] = "none",
    runs: Annotated[int, typer.Option(help="SARSA runs per reward.", min=1)] = 20,
    eval_episodes: Annotated[int, typer.Option(help="SARSA episodes per run.", min=1)] = 200,
    jobs: Jobs = CORES,
    cluster: Cluster = None,
    force: Force = False,
) -> None:
    """The paper's four-rooms experiment: demos, phase1, phase2, select, extend, evaluate."""
    d = prepare_folder(directory, list(FILES), force=force)
    path = {name: str(d / name) for name in FILES}
    art = four_rooms_reward(
        d,
        seed=seed,
        episodes=episodes,
        fit_expert=fit_expert,
        policy_features=policy_features,
        rank_tol=rank_tol,
        shaping=shaping,
        force=force,
        completion=completion,
    )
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
        jobs=jobs,
        cluster=cluster,
    )
    evaluate.show(art, path["eval.h5"], path["eval.png"])
    console.print(f"[bold green]done[/]: artifacts in {directory}/ (inspect with `ocrirl inspect`)")


PROFILES = {  # quick: this machine in a few minutes; paper: the paper's sizes (SPEC section 7)
    "quick": {"noise": "0,0.1,0.2", "runs": 2, "iterations": 20, "samples": 6000, "grid": 4},
    "paper": {"noise": "0,0.1,0.2,0.3", "runs": 10, "iterations": 20, "samples": 20000, "grid": 5},
}


def noise_levels(text: str) -> list[float]:
    try:
        levels = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise typer.BadParameter(f"--noise: '{text}' is not a comma-separated list of numbers") from None
    if not levels or any(not 0 <= x <= 1 for x in levels):
        raise typer.BadParameter("--noise: give probabilities in [0, 1], e.g. 0,0.1,0.2")
    return levels


@app.command("car-on-hill")
@handles_errors
def car_on_hill(
    directory: Annotated[
        str, typer.Option("--dir", help="Folder for every artifact and figure.")
    ] = "car-on-hill",
    profile: Annotated[
        Literal["quick", "paper"],
        typer.Option(help="quick: minutes on 2 cores; paper: the paper's sizes (10 runs, 4 noise levels)."),
    ] = "quick",
    noise: Annotated[
        str | None, typer.Option(help="Comma-separated noise levels (default: the profile's).")
    ] = None,
    seed: Seed = 0,
    episodes: Annotated[int, typer.Option(help="Demonstrations per noise level.", min=1)] = 20,
    jobs: Jobs = CORES,
    fqi: Fqi = "regrow",
    cluster: Cluster = None,
    force: Force = False,
) -> None:
    """The paper's car-on-the-hill experiment: for each noise level demos, phase1, phase2, select,
    extend and evaluate (FQI), each in DIR/noise-EPS/; then returns.png and trajectories.png in DIR."""
    from ocrirl_cli.plots import car_returns_png, car_trajectories_png

    settings = PROFILES[profile]
    levels = noise_levels(noise or settings["noise"])
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise UserError(f"'{directory}' exists and is not a folder")
    folders = [d / f"noise-{eps:g}" for eps in levels]
    figures = [d / "returns.png", d / "trajectories.png"]
    clash = [str(p) for p in figures if p.exists()] + [str(f) for f in folders if (f / "demos.h5").exists()]
    if clash and not force:
        raise UserError(f"'{directory}' already holds {', '.join(clash)}; pass --force to overwrite them")
    groups, titles = [], []
    for eps, folder in zip(levels, folders, strict=True):
        folder.mkdir(parents=True, exist_ok=True)
        path = {name: str(folder / name) for name in FILES}
        console.print(f"[bold]noise {eps:g}[/] -> {folder}/")
        art = car_reward(folder, noise=eps, seed=seed, episodes=episodes, force=force)
        art = evaluate.evaluate_stage(
            art,
            out=path["eval.h5"],
            force=force,
            seed=seed,
            plot=None,
            runs=settings["runs"],
            iterations=settings["iterations"],
            samples=settings["samples"],
            grid=settings["grid"],
            jobs=jobs,
            cluster=cluster,
            fqi=fqi,
        )
        evaluate.show(art, path["eval.h5"], None)
        groups.append(art["evaluate"])
        titles.append(f"noise {eps:g}")
    car_returns_png(str(figures[0]), groups, titles=titles)
    car_trajectories_png(str(figures[1]), groups, titles=titles)
    console.print(
        f"[bold green]done[/]: artifacts in {directory}/noise-*/, figures {figures[0]} and {figures[1]}"
    )
