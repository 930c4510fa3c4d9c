"""`ocrirl evaluate`: RL with the recovered reward against the default (original) reward.

Four rooms: SARSA learning curves. Car on the hill: FQI learning curves against iterations, with the
expert and behavioural cloning as references.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Annotated, Literal

import typer

from ocrirl_cli.common import (
    CORES,
    Cluster,
    Force,
    InPath,
    Jobs,
    OutPath,
    Seed,
    existing_file,
    handles_errors,
    load_input,
    make_params,
    refuse_above_memory,
    run_stage,
    summary_table,
)
from ocrirl_cli.plots import draw
from schemas.artifact import Artifact, read_artifact
from stages.common.errors import UserError
from stages.domains import EvaluateOptions, domain_named

SARSA = "SARSA (four rooms, --env with discrete states)"  # the options each learner reads
FQI = "FQI (car on the hill, --env with continuous states)"


def evaluate_stage(
    source: str | Artifact,
    *,
    out: str,
    force: bool,
    seed: int,
    plot: str | None,
    runs: int | None = None,
    episodes: int = 200,
    alpha: float = 0.5,
    temperature: float = 0.1,
    gamma: float = 0.99,
    max_steps: int = 1000,
    iterations: int = 20,
    samples: int = 10_000,
    grid: int = 5,
    jobs: int = 1,
    cluster: str | None = None,
    compare: list[str] | None = None,
    transfer: bool = False,
    mix: list[float] | None = None,
    env: str | None = None,
    rollouts: int = 10,
    fqi: str = "regrow",
    learner: str = "default",
    steps: int = 60_000,
) -> Artifact:
    artifact = load_input("evaluate", source, out=out, force=force)
    existing_file(plot, force=force, what="figure")
    domain = domain_named(artifact["demos"].params["domain"])
    if mix and not transfer:
        raise typer.BadParameter("--mix weighs the transfer task's rewards: add --transfer")
    if learner not in domain.learners:
        raise typer.BadParameter(
            f"--learner {learner}: {domain.title} learns with its own learner only (--learner dqn: "
            "imported demonstrations with continuous states and --env)"
        )
    if plot is not None and not domain.has_figures:
        raise typer.BadParameter(f"--plot: there is no figure of a {domain.name} evaluation")
    options = EvaluateOptions(
        runs=runs,
        episodes=episodes,
        alpha=alpha,
        temperature=temperature,
        gamma=gamma,
        max_steps=max_steps,
        iterations=iterations,
        samples=samples,
        grid=grid,
        jobs=jobs,
        cluster=cluster,
        compare=list(compare or []),
        transfer=transfer,
        mix=list(mix or []),
        env=env,
        rollouts=rollouts,
        fqi=fqi,
        learner=learner,
        steps=steps,
    )
    params = make_params("evaluate", domain=domain.name, **domain.evaluate_params(options))
    others = [
        read_artifact(path, needs=("demos", "extend"), stage="evaluate --compare") for path in compare or []
    ]
    for path, other in zip(compare or [], others, strict=True):
        if other["demos"].params["domain"] != domain.name:
            raise UserError(
                f"--compare '{path}' is a {other['demos'].params['domain']} reward, not {domain.name}"
            )
    options = replace(options, others=others)
    domain.check_evaluation(artifact, options)
    refuse_above_memory(
        8.0 * (runs or 20) * (5 * max(episodes, iterations) + 104 * 4) + 40.0 * samples, "evaluate", "--runs"
    )  # returns and steps of a few conditions per run and episode, Q tables, FQI samples

    def compute(art: Artifact, progress) -> tuple[dict, dict]:
        return domain.evaluate(art, options, seed=seed, progress=progress)

    art = run_stage(
        "evaluate", source=artifact, out=out, force=force, params=params, compute=compute, seed=seed
    )
    if plot is not None:
        draw(domain.evaluation_figure(art, options), plot)
    return art


def contrast_rows(info: dict) -> list[tuple[str, str]]:
    """The recovered reward against the default reward and each control: difference ± s.e."""
    groups = info.get("contrasts", [])
    if isinstance(groups, dict):  # car: from the start state over iterations, grid at the last
        named = [(c, "return from (-0.5, 0), mean over iterations") for c in groups["start"]]
        named += [(c, "grid mean, last iteration") for c in groups["grid_last"]]
    else:
        named = [(c, "mean return over all episodes") for c in groups]
    return [
        (
            f"{c['a']} - {c['b']}: {what}",
            f"{c['difference']:+.3g} ± {c['standard_error']:.2g} ({c['verdict']})",
        )
        for c, what in named
    ]


def table_diagnostic_rows(info: dict) -> list[tuple[str, str]]:
    """What the environment's table says of the rewards (`env_diagnostics`): the no-trap check
    of each learner's reward, and the AUC of the recovered values and of the counts against the
    task's optimal advantage (the share of demonstrated optimal actions each separates)."""
    rows = []
    for lab, t in info.get("traps", {}).items():
        reached = f"{t['trapped']} of {t['reached']} ({t['trapped_starts']} of {t['start_states']} starts)"
        rows.append((f"{lab}: trapped states (the env's own reaches the goal from)", reached))
    v = info.get("values_information")
    if v:
        for name, row in v["scores"].items():
            if name == "-R":
                continue
            auc = row["auc"]
            shown = "n/a" if auc["value"] is None else f"{auc['value']:.2f} (p {auc['p']:.2g})"
            adds = row.get("adds_to")
            extra = f"; adds to count, share, log pi-hat: p {adds['p']:.2g}" if adds else ""
            rows.append((f"{name}: AUC against the optimal advantage", shown + extra))
    return rows


def number_or_na(x: float | None, why: str = "n/a") -> str:
    return why if x is None else f"{x:.3g}"


def reference_rows(info: dict) -> list[tuple[str, str]]:
    """`evaluate --env`'s references, normalised returns and termination shares
    (`stages.domains.base.reference_scores`); none for files written before them."""
    if "references" not in info:
        return []
    refs = info["references"]
    d, rnd, bc = refs["demonstrator"], refs["random"], refs["bc"]
    rows = [
        (
            f"demonstrator: mean return ({d['episodes']} episodes, {d['from']})",
            number_or_na(d["mean_return"], "n/a: demos import saw no rewards"),
        ),
        (f"random policy: mean return ({rnd['episodes']} episodes)", number_or_na(rnd["mean_return"])),
        (f"BC ({bc['policy']}): mean return, same reset seeds", number_or_na(bc["mean_return"])),
    ]
    why = "n/a: needs the demonstrator's return above random's"
    for lab, v in info["normalised_return"].items():
        value = f"{number_or_na(v['last_10_percent'], why)} / {number_or_na(v['over_training'], why)}"
        rows.append((f"{lab}: normalised return (0 random, 1 demonstrator), last 10% / all", value))
    for lab, v in info["terminated_share"].items():
        value = f"{v['last_10_percent']:.0%} / {v['over_training']:.0%}"
        rows.append((f"{lab}: episodes ended by termination, last 10% / all", value))
    rows.append(
        (
            "episodes ended by termination: demonstrator / random / BC",
            f"{d['terminated_share']:.0%} / {rnd['terminated_share']:.0%} / {bc['terminated_share']:.0%}",
        )
    )
    return rows


def show(art: Artifact, out: str, plot: str | None) -> None:
    i = art["evaluate"].info
    if "final_start_return" in i:
        rows = [
            (f"{lab}: return from (-0.5, 0), last iteration", v) for lab, v in i["final_start_return"].items()
        ]
        rows += [
            (f"{lab}: mean over the start grid, last iteration", v)
            for lab, v in i["final_grid_return"].items()
        ]
        rows += [
            (f"{lab}: return from (-0.5, 0), first iteration", v)
            for lab, v in i["first_iteration_start_return"].items()
        ]
        rows += [
            (
                "expert: from (-0.5, 0) / grid mean",
                f"{i['expert_start_return']:.4g} / {i['expert_grid_return']:.4g}",
            ),
            ("BC: from (-0.5, 0) / grid mean", f"{i['bc_start_return']:.4g} / {i['bc_grid_return']:.4g}"),
        ]
    elif "mean_return_over_iterations" in i:  # FQI on a gymnasium environment
        if "final_mean_return" in i:
            rows = [
                (f"{lab}: greedy return, last 10% of iterations", v)
                for lab, v in i["final_mean_return"].items()
            ]
        else:  # files before the references: the last iteration
            rows = [(f"{lab}: greedy return, last iteration", v) for lab, v in i["final_return"].items()]
        rows += [
            (f"{lab}: greedy return, mean over iterations", v)
            for lab, v in i["mean_return_over_iterations"].items()
        ]
        rows += reference_rows(i)
    else:
        rows = [(f"{lab}: mean return, last 10% of episodes", v) for lab, v in i["final_mean_return"].items()]
        rows += [(f"{lab}: mean return over all episodes", v) for lab, v in i["area_under_curve"].items()]
        rows += [
            (
                f"{lab}: "
                + ("trained as extended, in" if r.get("as_extended") else "rescaled to [-1, 0] from"),
                f"[{r['from_min']:.4g}, {r['from_max']:.4g}]",
            )
            for lab, r in i["rescale"].items()
        ]
        for coverage, distances in i.get("epic", {}).items():
            rows += [
                (f"{lab}: EPIC distance to the env's reward ({coverage})", "n/a" if d is None else f"{d:.3f}")
                for lab, d in distances.items()
            ]
        if "bc_mean_return" in i:
            rows.append(("BC (empirical policy, no learning): mean return", i["bc_mean_return"]))
        rows += reference_rows(i)
        rows += table_diagnostic_rows(i)
    rows += contrast_rows(i)
    rows.append(("written", out))
    if plot:
        rows.append(("figure", plot))
    summary_table("evaluate", rows)


@handles_errors
def command(
    source: InPath = "model.h5",
    out: OutPath = "eval.h5",
    runs: Annotated[
        int | None,
        typer.Option(
            help="Independent runs per reward (default: four rooms 20, car on the hill 10, --env with "
            "discrete states 10, --env with continuous states 3).",
            min=1,
        ),
    ] = None,
    episodes: Annotated[int, typer.Option(help=f"{SARSA}: training episodes per run.", min=1)] = 200,
    alpha: Annotated[float, typer.Option(help=f"{SARSA}: step size.", min=0, max=1)] = 0.5,
    temperature: Annotated[
        float, typer.Option(help=f"{SARSA}: temperature of the Boltzmann policy.", min=0)
    ] = 0.1,
    gamma: Annotated[
        float,
        typer.Option(
            help=f"{SARSA}: discount of the agent (FQI takes the domain's: car 0.95, --env with "
            "continuous states the demonstrations', demos import --gamma).",
            min=0,
            max=1,
        ),
    ] = 0.99,
    max_steps: Annotated[
        int,
        typer.Option(
            help="Four rooms and --env: step cap per episode (SARSA's training episodes, FQI's greedy "
            "episodes, the reference policies'; the environment's own time limit applies too).",
            min=1,
        ),
    ] = 1000,
    iterations: Annotated[int, typer.Option(help=f"{FQI}: iterations.", min=1)] = 20,
    samples: Annotated[
        int,
        typer.Option(
            help=f"{FQI}: transitions of a uniformly random policy per run (car: from uniform states; "
            "--env: stepped from the environment's resets, beside the demonstrations' own).",
            min=10,
        ),
    ] = 10_000,
    grid: Annotated[
        int, typer.Option(help="Car on the hill: start states per dimension of the evaluation grid.", min=1)
    ] = 5,
    jobs: Jobs = CORES,
    cluster: Cluster = None,
    compare: Annotated[
        list[str] | None,
        typer.Option(
            help="Four rooms: another reward file (`ocrirl baseline` "
            "or another OCR-IRL run) to train on as well; repeatable."
        ),
    ] = None,
    transfer: Annotated[
        bool,
        typer.Option(
            "--transfer",
            help="Four rooms: move the goal to a random cell of the "
            "lower-right room in each run and train on (1 - a) R_default + a R.",
        ),
    ] = False,
    mix: Annotated[
        str | None,
        typer.Option(help="Four rooms, --transfer: comma-separated weights a (default 0.2,0.5,0.8)."),
    ] = None,
    env: Annotated[
        str | None,
        typer.Option(
            "--env",
            help="Imported demonstrations: a gymnasium environment id to learn in with its own reward, "
            "the recovered one and the controls (discrete actions): SARSA for discrete observations, "
            "FQI for Box observations. MODULE:ID imports MODULE first (it must be on PYTHONPATH), "
            "which registers your own environment.",
        ),
    ] = None,
    rollouts: Annotated[
        int,
        typer.Option(help="--env with continuous states: greedy episodes per FQI iteration.", min=1),
    ] = 10,
    fqi: Annotated[
        Literal["refit", "regrow", "random-trees"],
        typer.Option(
            help=f"{FQI}: how it grows its extra-trees. regrow (default): on the "
            "targets every 7 iterations, split to the end, leaf values refitted in between (3.9x "
            "faster; learning curves equal to refit's by our equivalence test); refit: new trees "
            "every iteration (the usual method, the reference); random-trees: once, on noise "
            "(fastest, converges later). docs/choices.md.",
        ),
    ] = "regrow",
    learner: Annotated[
        Literal["default", "dqn"],
        typer.Option(
            help="default: the domain's learner (SARSA, FQI); dqn: stable-baselines3's DQN trained on "
            "--env with continuous (Box) states (the sb3 extra: pip install -e '.[sb3]'; --iterations "
            "is then its number of checkpoints, --steps its budget).",
        ),
    ] = "default",
    steps: Annotated[
        int, typer.Option(help="--learner dqn: environment steps each condition trains for.", min=100)
    ] = 60_000,
    seed: Seed = 0,
    plot: Annotated[str | None, typer.Option(help="Write the learning curves to this PNG file.")] = None,
    force: Force = False,
) -> None:
    """RL with the recovered reward against the default reward: SARSA (four rooms), FQI (car), --env.

    Four rooms: SARSA agents trained with the default reward and with the recovered merged reward
    (rescaled to the default reward's range [-1, 0]); their returns under the default reward.
    Car on the hill: FQI trained with the original reward and with the extended recovered reward;
    the greedy policy's discounted return per iteration, from (-0.5, 0) and over a grid of starts;
    the noise-free expert and behavioural cloning as references. Imported demonstrations: --env
    names a gymnasium environment, learnt in by SARSA (discrete states) or FQI (continuous).
    """
    weights = None
    if mix is not None:
        try:
            weights = [float(x) for x in mix.split(",") if x.strip()]
        except ValueError:
            raise typer.BadParameter(f"--mix: '{mix}' is not a comma-separated list of numbers") from None
        if not weights or not all(0 < w <= 1 for w in weights):
            raise typer.BadParameter("--mix: weights must lie in (0, 1]")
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
        iterations=iterations,
        samples=samples,
        grid=grid,
        jobs=jobs,
        cluster=cluster,
        seed=seed,
        plot=plot,
        compare=compare,
        transfer=transfer,
        mix=weights,
        env=env,
        rollouts=rollouts,
        fqi=fqi,
        learner=learner,
        steps=steps,
    )
    show(art, out, plot)
