"""`ocrirl reproduce DOMAIN --dir DIR`: every experiment of the paper's section 7, its figures, and
REPORT.md: each claim of the paper, our figure, our number, agree or not."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from ocrirl_cli import baseline, evaluate, extend, run
from ocrirl_cli.common import CORES, Cluster, Force, Fqi, Jobs, Seed, console, handles_errors
from ocrirl_cli.plots import car_returns_png, car_trajectories_png, learning_curves_png
from schemas.artifact import Group, atomic_path, read_artifact
from stages.domains import Domain
from stages.domains.car_on_hill.claims import car_claims, iterations_to_expert
from stages.domains.car_on_hill.domain import CAR_ON_HILL
from stages.domains.four_rooms.claims import four_rooms_claims
from stages.domains.four_rooms.domain import FOUR_ROOMS

app = typer.Typer(no_args_is_help=True, help="Regenerate the paper's experiments and a written comparison.")


def _row(claim: str, figure: str, number: str, verdict: str) -> str:
    return f"| {claim} | {figure} | {number} | {verdict} |"


def _write(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text)


def _curves(path: Path, g: Group, runs: int, title: str) -> None:
    ref = ("BC", g.info["bc_mean_return"]) if "bc_mean_return" in g.info else None
    learning_curves_png(
        str(path),
        mean=g["mean"],
        std=g["std"],
        labels=g.info["labels"],
        runs=runs,
        title=title,
        reference=ref,
    )


@app.command("four-rooms")
@handles_errors
def four_rooms(
    directory: Annotated[
        str, typer.Option("--dir", help="Folder for the artifacts, figures and REPORT.md.")
    ] = ("reproduce-four-rooms"),
    seed: Seed = 0,
    runs: Annotated[int, typer.Option(help="SARSA repetitions per reward (the paper: 20).", min=2)] = 20,
    episodes: Annotated[int, typer.Option(help="Demonstrations (the paper: 50).", min=1)] = 50,
    eval_episodes: Annotated[int, typer.Option(help="SARSA episodes per run.", min=1)] = 200,
    jobs: Jobs = CORES,
    noise: Annotated[str, typer.Option(help="Noise levels of the noisy-expert experiment.")] = "0.1,0.2",
    cluster: Cluster = None,
    force: Force = False,
) -> None:
    """Four rooms: the original task against ME-IRL, LPAL, CR-IRL and BC; transfer; noisy experts."""
    levels = run.noise_levels(noise)
    d = run.prepare_folder(directory, ["REPORT.md"], force=force)
    figures: dict[str, str] = {}
    sarsa = {
        "episodes": eval_episodes,
        "alpha": 0.5,
        "temperature": 0.1,
        "gamma": 0.99,
        "max_steps": 1000,
        "jobs": jobs,
        "cluster": cluster,
    }

    def rewards_in(folder: Path, eps: float) -> list[str]:
        folder.mkdir(exist_ok=True)
        run.four_rooms_reward(folder, seed=seed, episodes=episodes, force=force, noise=eps)
        names = ["me-irl", "lpal", "cr-irl"] if eps == 0 else ["me-irl"]
        for name in names:
            baseline.baseline_stage(
                name, str(folder / "demos.h5"), out=str(folder / f"{name}.h5"), force=force
            )
        return [str(folder / f"{name}.h5") for name in names]

    base = d / "original"
    console.print("[bold]original task[/]")
    compare = rewards_in(base, 0.0)
    figures["reward"] = "four_rooms_reward.png"
    shutil.copyfile(base / "reward.png", d / figures["reward"])
    original = evaluate.evaluate_stage(
        str(base / "model.h5"),
        out=str(base / "eval.h5"),
        force=force,
        seed=seed,
        plot=None,
        runs=runs,
        compare=compare,
        **sarsa,
    )["evaluate"]
    figures["original"] = "four_rooms_original.png"
    _curves(d / figures["original"], original, runs, "four rooms, original task")
    console.print("[bold]transfer[/]")
    transfer = evaluate.evaluate_stage(
        str(base / "model.h5"),
        out=str(base / "transfer.h5"),
        force=force,
        seed=seed,
        plot=None,
        runs=runs,
        compare=compare[:1],
        transfer=True,
        mix=[0.2, 0.5, 0.8],
        **sarsa,
    )["evaluate"]
    figures["transfer"] = "four_rooms_transfer.png"
    _curves(d / figures["transfer"], transfer, runs, "four rooms, transfer (moved goal)")
    noisy = {}
    for eps in levels:
        console.print(f"[bold]noise {eps:g}[/]")
        folder = d / f"noise-{eps:g}"
        other = rewards_in(folder, eps)
        noisy[eps] = evaluate.evaluate_stage(
            str(folder / "model.h5"),
            out=str(folder / "eval.h5"),
            force=force,
            seed=seed,
            plot=None,
            runs=runs,
            compare=other,
            **sarsa,
        )["evaluate"]
        figures[f"noise {eps:g}"] = f"four_rooms_noise_{eps:g}.png"
        _curves(d / figures[f"noise {eps:g}"], noisy[eps], runs, f"four rooms, expert noise {eps:g}")
    console.print("[bold]completion by the optimal value[/]")
    done = d / "completed"
    done.mkdir(exist_ok=True)
    extend.extend_stage(
        str(base / "reward.h5"),
        out=str(done / "model.h5"),
        force=force,
        completion="optimal-value",
    )
    completed = evaluate.evaluate_stage(
        str(done / "model.h5"),
        out=str(done / "eval.h5"),
        force=force,
        seed=seed,
        plot=None,
        runs=runs,
        **sarsa,
    )["evaluate"]
    figures["completed"] = "four_rooms_completed.png"
    _curves(d / figures["completed"], completed, runs, "four rooms, every reward completed by Q* - V*")

    rows = [_row(*claim) for claim in four_rooms_claims(original, transfer, noisy, figures)]
    experiments = {"original": original, "transfer": transfer} | {f"noise {e:g}": g for e, g in noisy.items()}
    experiments["original, completed by Q* - V*"] = completed
    rankings = {"original": read_artifact(base / "model.h5")["extend"].info.get("ranking", {})}
    rankings["original, completed by Q* - V*"] = read_artifact(done / "model.h5")["extend"].info["ranking"]
    text = (
        _report_header(FOUR_ROOMS, directory, seed)
        + "\n".join(rows)
        + "\n\n"
        + contribution_section(experiments, rankings)
        + "\n"
        + _four_rooms_numbers(original, transfer, noisy)
        + "\n"
        + "".join(f"![{k}]({v})\n\n" for k, v in figures.items())
    )
    _write(d / "REPORT.md", text)
    console.print(f"[bold green]done[/]: {d / 'REPORT.md'}")


def contribution_section(experiments: dict[str, Group], rankings: dict[str, dict]) -> str:
    """The recovered reward against its controls (support indicator, -R), extended and trained
    alike: the method's own contribution, difference ± s.e. of the per-run mean returns."""
    lines = [
        "## The method's own contribution: the recovered reward against its controls\n",
        "The support indicator (0 on the demonstrated pairs, the fill elsewhere) and the negated "
        "reward -R go through the same extension, completion and learner with the same seeds. "
        "A difference within two standard errors means the recovered values themselves add "
        "nothing measurable to what the demonstrations' support gives.\n",
        "| experiment | recovered - default | recovered - support indicator | recovered - (-R) |",
        "| --- | --- | --- | --- |",
    ]
    for name, g in experiments.items():
        found = {
            c["b"].split(" alpha=")[0]: c
            for c in g.info.get("contrasts", [])
            if c["a"] in ("ocr-irl", "ocr-irl alpha=0.8")
        }
        cells = [
            f"{found[b]['difference']:+.1f} ± {found[b]['standard_error']:.1f} ({found[b]['verdict']})"
            if b in found
            else "—"
            for b in ("default", "control: support", "control: negated")
        ]
        if name == "transfer":
            name = "transfer (alpha = 0.8)"
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "| reward | demonstrated action ranked strictly highest | ties |", "| --- | --- | --- |"]
    for name, ranking in rankings.items():
        for label, r in ranking.items():
            lines.append(f"| {name}: {label} | {100 * r['strict']:.0f}% | {100 * r['tie']:.0f}% |")
    return "\n".join(lines) + "\n"


def _report_header(domain: Domain, directory: str, seed: int | None = None) -> str:
    command, title = domain.name, domain.title
    seeded = f" --seed {seed}" if seed is not None else ""
    return (
        f"# Reproduction report: {title}\n\nGenerated by `ocrirl reproduce {command} --dir "
        f"{directory}{seeded}`. "
        "A claim agrees when our difference (mean over runs, ± one standard error) exceeds twice "
        "its standard error, disagrees when it is below minus twice, and is inconclusive in between. "
        "Nothing was tuned to match the paper; the defaults were chosen on seeds 0–9 "
        "(docs/choices.md) and a report is meant to be made with another seed.\n\n"
        "| claim of the paper | figure | our number | verdict |\n"
        "| --- | --- | --- | --- |\n"
    )


def _four_rooms_numbers(original: Group, transfer: Group, noisy: dict) -> str:
    lines = [
        "| experiment | reward | mean return, all episodes | mean return, last 10% |",
        "| --- | --- | --- | --- |",
    ]
    for name, g in [("original", original), ("transfer", transfer)] + [
        (f"noise {e:g}", g) for e, g in noisy.items()
    ]:
        for label in g.info["labels"]:
            lines.append(
                f"| {name} | {label} | {g.info['area_under_curve'][label]:.1f} | "
                f"{g.info['final_mean_return'][label]:.1f} |"
            )
        if "bc_mean_return" in g.info:
            lines.append(f"| {name} | BC (no learning) | {g.info['bc_mean_return']:.1f} | |")
    return "\n".join(lines) + "\n"


@app.command("car-on-hill")
@handles_errors
def car_on_hill(
    directory: Annotated[
        str, typer.Option("--dir", help="Folder for the artifacts, figures and REPORT.md.")
    ] = ("reproduce-car-on-hill"),
    profile: Annotated[str, typer.Option(help="quick or paper (10 runs, noise 0, 0.1, 0.2, 0.3).")] = "paper",
    noise: Annotated[
        str | None, typer.Option(help="Comma-separated noise levels (default: the profile's).")
    ] = None,
    seed: Seed = 0,
    jobs: Jobs = CORES,
    fqi: Fqi = "regrow",
    cluster: Cluster = None,
    force: Force = False,
) -> None:
    """Car on the hill: FQI with the recovered and the original reward, BC, for several noise levels."""
    if profile not in run.PROFILES:
        raise typer.BadParameter("--profile: choose quick or paper")
    d = run.prepare_folder(directory, ["REPORT.md"], force=force)
    settings = run.PROFILES[profile]
    groups = {}
    for eps in run.noise_levels(noise or settings["noise"]):
        folder = d / f"noise-{eps:g}"
        folder.mkdir(exist_ok=True)
        console.print(f"[bold]noise {eps:g}[/]")
        art = run.car_reward(folder, noise=eps, seed=seed, episodes=20, force=force)
        shutil.copyfile(folder / "reward.png", d / f"car_reward_noise_{eps:g}.png")
        groups[eps] = evaluate.evaluate_stage(
            art,
            out=str(folder / "eval.h5"),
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
        )["evaluate"]
    titles = [f"noise {e:g}" for e in groups]
    car_returns_png(str(d / "car_returns.png"), list(groups.values()), titles=titles)
    car_trajectories_png(str(d / "car_trajectories.png"), list(groups.values()), titles=titles)
    _write(d / "REPORT.md", car_report(groups, directory, seed))
    console.print(f"[bold green]done[/]: {d / 'REPORT.md'}")


def car_report(groups: dict[float, Group], directory: str, seed: int | None = None) -> str:
    table = [
        "| noise | reward | iterations to 90% of the expert (median) | return from (-0.5, 0), last "
        "iteration | grid mean, last iteration |",
        "| --- | --- | --- | --- | --- |",
    ]
    for eps, g in groups.items():
        its = iterations_to_expert(g)
        for m, label in enumerate(g.info["labels"]):
            r = g["returns_start"][m][:, -1].mean()
            table.append(
                f"| {eps:g} | FQI, {label} | {np.median(its[m]):g} | {r:.3f} | "
                f"{g['returns_grid'][m][:, -1].mean():.3f} |"
            )
        table.append(
            f"| {eps:g} | expert / BC | | {g['reference_start'][0]:.3f} / {g['reference_start'][1]:.3f} | "
            f"{g['reference_grid'][0]:.3f} / {g['reference_grid'][1]:.3f} |"
        )
    rows = [_row(*claim) for claim in car_claims(groups)]
    contribution = [
        "## The method's own contribution: the recovered reward against its controls\n",
        "FQI on the same samples with the support indicator (0 on the demonstrations' support, the "
        "fill elsewhere) and with -R, extended by the same model. Return from (-0.5, 0) averaged "
        "over the iterations, and the grid mean at the last iteration: recovered minus control, "
        "± s.e. over runs.\n",
        "| noise | − original (start) | − support (start) | − (−R) (start) | − support (grid, last) "
        "| − (−R) (grid, last) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for eps, g in groups.items():
        found = g.info.get("contrasts", {})
        start = {c["b"]: c for c in found.get("start", [])}
        grid = {c["b"]: c for c in found.get("grid_last", [])}

        def cell(d: dict, b: str) -> str:
            c = d.get(b)
            return (
                "—" if c is None else f"{c['difference']:+.3f} ± {c['standard_error']:.3f} ({c['verdict']})"
            )

        contribution.append(
            f"| {eps:g} | {cell(start, 'original')} | {cell(start, 'control: support')} | "
            f"{cell(start, 'control: negated')} | {cell(grid, 'control: support')} | "
            f"{cell(grid, 'control: negated')} |"
        )
    return (
        _report_header(CAR_ON_HILL, directory, seed)
        + "\n".join(rows)
        + "\n\n"
        + "\n".join(contribution)
        + "\n\n"
        + "\n".join(table)
        + "\n\n![returns](car_returns.png)\n\n![trajectories](car_trajectories.png)\n\n"
        + "The extended reward of each noise level over the (p, v) plane, per action, the "
        "demonstrations on top:\n\n"
        + "".join(f"![reward, noise {e:g}](car_reward_noise_{e:g}.png)\n" for e in groups)
    )
