"""`ocrirl demos DOMAIN`: expert options and call-and-return demonstrations."""

from __future__ import annotations

from typing import Annotated

import numpy as np
import typer

from ocrirl_cli.common import (
    Force,
    OutPath,
    Seed,
    existing_file,
    handles_errors,
    make_params,
    run_stage,
    summary_table,
)
from schemas.artifact import Artifact
from schemas.shipped import FOUR_ROOMS_OPTIONS, load_options, save_options
from stages.four_rooms import FourRooms
from stages.option_critic import OptionCriticConfig, learn_options
from stages.pipeline import demos_four_rooms

app = typer.Typer(no_args_is_help=True, help="Expert options and demonstrations of a domain.")


def four_rooms_demos(
    *,
    out: str,
    episodes: int,
    seed: int,
    max_steps: int,
    learn: bool,
    oc_episodes: int,
    save_options_to: str | None,
    force: bool,
) -> Artifact:
    params = make_params(
        "demos",
        domain="four-rooms",
        episodes=episodes,
        max_steps=max_steps,
        learn_options=learn,
        oc_episodes=oc_episodes,
    )
    existing_file(save_options_to, force=force, what="options file")
    env = FourRooms()
    options_seed, demos_seed = np.random.SeedSequence(seed).spawn(2)

    def compute(_: Artifact, progress) -> tuple[dict, dict]:
        if learn:
            options = learn_options(
                env, OptionCriticConfig(episodes=oc_episodes), np.random.default_rng(options_seed)
            )
            provenance = {
                "command": f"ocrirl demos four-rooms --learn-options --oc-episodes {oc_episodes} "
                f"--seed {seed}",
                "seed": seed,
                "oc_episodes": oc_episodes,
            }
        else:
            options, provenance = load_options(
                FOUR_ROOMS_OPTIONS, n_states=env.n_states, n_actions=env.n_actions
            )
        progress(0.5)
        arrays, info = demos_four_rooms(
            env, options, episodes=episodes, max_steps=max_steps, rng=np.random.default_rng(demos_seed)
        )
        info["options"] = provenance | {"source": "learned" if learn else "shipped"}
        if save_options_to is not None:
            save_options(options, save_options_to, provenance)
        return arrays, info

    return run_stage("demos", source=None, out=out, force=force, params=params, compute=compute, seed=seed)


@app.command("four-rooms")
@handles_errors
def four_rooms(
    out: OutPath = "demos.h5",
    episodes: Annotated[int, typer.Option(help="Number of demonstrations (trajectories).", min=1)] = 50,
    seed: Seed = 0,
    max_steps: Annotated[int, typer.Option(help="Step cap that truncates an episode.", min=1)] = 1000,
    learn_options_: Annotated[
        bool,
        typer.Option(
            "--learn-options",
            help="Learn the options afresh with option-critic instead of "
            "using the shipped ones (data/four_rooms_options.npz).",
        ),
    ] = False,
    oc_episodes: Annotated[int, typer.Option(help="Option-critic learning episodes.", min=1)] = 1000,
    save_options_to: Annotated[
        str | None, typer.Option("--save-options", help="Also write the options used to this .npz file.")
    ] = None,
    force: Force = False,
) -> None:
    """Four rooms (Sutton et al. 1999): 4 option-critic options, call-and-return demonstrations.

    The shipped options were made by `ocrirl demos four-rooms --learn-options --seed 0
    --save-options data/four_rooms_options.npz`; with the same seed, shipped and learned give
    identical demonstrations.
    """
    show(
        four_rooms_demos(
            out=out,
            episodes=episodes,
            seed=seed,
            max_steps=max_steps,
            learn=learn_options_,
            oc_episodes=oc_episodes,
            save_options_to=save_options_to,
            force=force,
        ),
        out,
    )


def show(art: Artifact, out: str) -> None:
    info = art["demos"].info
    summary_table(
        "demos four-rooms",
        [
            ("trajectories", info["n_trajectories"]),
            ("steps", info["n_steps"]),
            ("mean length", info["mean_length"]),
            ("reached goal", info["absorbed"]),
            ("options", info["options"]["source"]),
            ("written", out),
        ],
    )
