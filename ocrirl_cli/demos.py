"""`ocrirl demos DOMAIN`: expert options and call-and-return demonstrations."""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
import typer

from ocrirl_cli.common import (
    Force,
    OutPath,
    Seed,
    existing_file,
    handles_errors,
    make_params,
    refuse_above_memory,
    run_stage,
    summary_table,
)
from schemas.artifact import Artifact
from schemas.imports import imported_demonstrations, read_demonstrations, read_state_features
from schemas.shipped import (
    CAR_EXPERTS,
    FOUR_ROOMS_OPTIONS,
    load_car_experts,
    load_options,
    save_car_experts,
    save_options,
)
from stages.domains import domain_named
from stages.domains.car_on_hill.demos import GaussianExpertSpec
from stages.domains.car_on_hill.stages import demonstrations_of_seed as car_demonstrations
from stages.domains.four_rooms.stages import demonstrations_of_seed as four_rooms_demonstrations
from stages.domains.four_rooms.world import FourRooms
from stages.domains.imported.continuous import RBF_WIDTH, default_rbf_per_dim, imported_continuous_demos
from stages.domains.imported.tabular import imported_tabular_demos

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
    noise: float = 0.0,
) -> Artifact:
    params = make_params(
        "demos",
        domain="four-rooms",
        episodes=episodes,
        max_steps=max_steps,
        learn_options=learn,
        oc_episodes=oc_episodes,
        noise=noise,
    )
    existing_file(save_options_to, force=force, what="options file")
    refuse_above_memory(48.0 * episodes, f"{episodes:,} demonstrations", "--episodes")  # >= 1 step each
    env = FourRooms()

    def compute(_: Artifact, progress) -> tuple[dict, dict]:
        arrays, info, options, provenance = four_rooms_demonstrations(
            env,
            seed=seed,
            learn=learn,
            oc_episodes=oc_episodes,
            shipped=lambda: load_options(FOUR_ROOMS_OPTIONS, n_states=env.n_states, n_actions=env.n_actions),
            episodes=episodes,
            max_steps=max_steps,
            noise=noise,
            progress=progress,
        )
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
    noise: Annotated[
        float, typer.Option(help="Probability that the expert takes a random action.", min=0, max=1)
    ] = 0.0,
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
            noise=noise,
        ),
        out,
    )


def show(art: Artifact, out: str) -> None:
    title, rows = domain_named(art["demos"].params["domain"]).demos_summary(art["demos"].info)
    summary_table(title, [*rows, ("written", out)])


def car_demos(
    *,
    out: str,
    episodes: int,
    seed: int,
    max_steps: int,
    noise: float,
    spread_p: float,
    spread_v: float,
    learn: bool,
    save_experts_to: str | None,
    rbf_per_dim: int,
    rbf_width: float,
    ridge: float,
    l2: float,
    force: bool,
) -> Artifact:
    params = make_params(
        "demos",
        domain="car-on-hill",
        episodes=episodes,
        max_steps=max_steps,
        noise=noise,
        spread_p=spread_p,
        spread_v=spread_v,
        learn_experts=learn,
        rbf_per_dim=rbf_per_dim,
        rbf_width=rbf_width,
        ridge=ridge,
        l2=l2,
    )
    existing_file(save_experts_to, force=force, what="experts file")
    refuse_above_memory(64.0 * episodes, f"{episodes:,} demonstrations", "--episodes")  # >= 1 step each
    spec = GaussianExpertSpec(rbf_per_dim=rbf_per_dim, rbf_width=rbf_width, ridge=ridge, l2=l2)

    def compute(_: Artifact, progress) -> tuple[dict, dict]:
        arrays, info, experts, provenance = car_demonstrations(
            spec,
            seed=seed,
            learn=learn,
            shipped=lambda: load_car_experts(CAR_EXPERTS),
            episodes=episodes,
            noise=noise,
            spread=np.array([spread_p, spread_v]),
            horizon=max_steps,
            progress=progress,
        )
        if save_experts_to is not None:
            save_car_experts(experts, save_experts_to, provenance)
        return arrays, info

    return run_stage("demos", source=None, out=out, force=force, params=params, compute=compute, seed=seed)


@app.command("car-on-hill")
@handles_errors
def car_on_hill(
    out: OutPath = "demos.h5",
    noise: Annotated[
        float, typer.Option(help="Probability that the expert takes a random action.", min=0, max=1)
    ] = 0.0,
    episodes: Annotated[
        int, typer.Option(help="Demonstrations (each runs option 0, then option 1).", min=1)
    ] = 20,
    seed: Seed = 0,
    max_steps: Annotated[int, typer.Option(help="Horizon of an episode.", min=1)] = 100,
    spread_p: Annotated[float, typer.Option(help="Start positions uniform in -0.5 +- this.", min=0)] = 0.1,
    spread_v: Annotated[float, typer.Option(help="Start velocities uniform in 0 +- this.", min=0)] = 0.1,
    learn_experts_: Annotated[
        bool,
        typer.Option(
            "--learn-experts",
            help="Learn the options' FQI experts "
            "afresh instead of using the shipped tables (data/car_on_hill_experts.npz).",
        ),
    ] = False,
    save_experts_to: Annotated[
        str | None, typer.Option("--save-experts", help="Also write the experts used to this .npz file.")
    ] = None,
    rbf_per_dim: Annotated[
        int, typer.Option(help="RBF centres per state dimension (uniform grid).", min=2)
    ] = 5,
    rbf_width: Annotated[float, typer.Option(help="RBF width in per-dimension scaled coordinates.")] = 0.5,
    ridge: Annotated[float, typer.Option(help="Ridge penalty of the Gaussian policies' fit.")] = 1e-2,
    l2: Annotated[float, typer.Option(help="L2 penalty of the sigmoid terminations' fit.", min=0)] = 1e-3,
    force: Force = False,
) -> None:
    """Car on the hill (Ernst et al. 2005): two hand-crafted options with FQI experts, noisy demonstrations.

    The shipped experts were made by `ocrirl demos car-on-hill --learn-experts --seed 0
    --save-experts data/car_on_hill_experts.npz`. The expert's Gaussian RBF policies and sigmoid
    terminations are fitted to the demonstrations and stored in /demos/expert.
    """
    art = car_demos(
        out=out,
        episodes=episodes,
        seed=seed,
        max_steps=max_steps,
        noise=noise,
        spread_p=spread_p,
        spread_v=spread_v,
        learn=learn_experts_,
        save_experts_to=save_experts_to,
        rbf_per_dim=rbf_per_dim,
        rbf_width=rbf_width,
        ridge=ridge,
        l2=l2,
        force=force,
    )
    show(art, out)


def import_demos(
    path: str,
    *,
    out: str,
    gamma: float,
    l2: float,
    n_states: int | None,
    n_actions: int | None,
    force: bool,
    state_features: str | None = None,
    rbf_per_dim: int | None = None,
    rbf_width: float | None = None,
    episode_ends: str | None = None,
) -> Artifact:
    """The /demos group of a user's demonstrations (an .npz or a Minari dataset folder:
    schemas.imports) with the fitted expert: the tabular domain for integer states, the
    continuous one for float vectors. `episode_ends` says how the episodes ended where the file
    does not (absorbed or truncated; None: their lengths tell, `schemas.imports.ends_by_length`)."""
    arrays, fmt = read_demonstrations(path)
    if state_features is not None:
        if "state_features" in arrays:
            raise typer.BadParameter("--state-features: the demonstrations hold state_features already")
        arrays["state_features"] = read_state_features(state_features)
    imported = imported_demonstrations(
        arrays, n_states=n_states, n_actions=n_actions, assume_ends=episode_ends
    )
    demos, A = imported.demos, imported.n_actions
    K = int(demos.option.max()) + 1
    source = {
        "path": str(path),
        "format": fmt,
        "option_labels": imported.labelled,
        "episode_ends": imported.ends,
        "rewards": "rewards" in arrays,  # the environment's rewards: the demonstrator's return
    }
    common = {
        "source": str(path),
        "format": fmt,
        "gamma": gamma,
        "l2": l2,
        "n_actions": n_actions,
        "episode_ends": episode_ends,
    }
    if imported.continuous:
        source["rbf_grid"] = "default" if rbf_per_dim is None else "--rbf-per-dim"
        source["state_box"] = (
            ("the dataset's observation space" if fmt == "minari" else "the file's state_bounds")
            if imported.bounds_given
            else "the demonstrations' range"
        )
        if rbf_per_dim is None:
            rbf_per_dim = default_rbf_per_dim(demos.state.shape[1])
        rbf_width = RBF_WIDTH if rbf_width is None else rbf_width
        params = make_params(
            "demos", domain="continuous", rbf_per_dim=rbf_per_dim, rbf_width=rbf_width, **common
        )
        refuse_above_memory(
            # the steps' feature rows, and the (A, A) one-hot action table of the policy class
            8.0 * len(demos.action) * (rbf_per_dim ** demos.state.shape[1] + 1) * (K + A + 2) + 8.0 * A * A,
            f"{len(demos.action):,} steps and {A:,} actions",
            "--rbf-per-dim",
        )

        def compute(_: Artifact, progress) -> tuple[dict, dict]:
            return imported_continuous_demos(
                demos,
                n_actions=A,
                bounds=imported.bounds,
                gamma=gamma,
                l2=l2,
                rbf_per_dim=rbf_per_dim,
                rbf_width=rbf_width,
                source=source,
            )

    else:
        for name, value in (("--rbf-per-dim", rbf_per_dim), ("--rbf-width", rbf_width)):
            if value is not None:
                raise typer.BadParameter(
                    f"{name} is the feature grid of continuous states; these are indices"
                )
        S = imported.n_states
        params = make_params("demos", domain="tabular", n_states=n_states, **common)
        refuse_above_memory(
            8.0 * (S * A * K) * 8 + 8.0 * A * A, f"{S:,} states and {A:,} actions", "--n-states"
        )

        def compute(_: Artifact, progress) -> tuple[dict, dict]:
            return imported_tabular_demos(
                demos,
                n_states=S,
                n_actions=A,
                gamma=gamma,
                l2=l2,
                source=source,
                state_features=arrays.get("state_features"),
            )

    return run_stage("demos", source=None, out=out, force=force, params=params, compute=compute)


@app.command("import")
@handles_errors
def import_command(
    path: Annotated[
        str,
        typer.Argument(help="An .npz of demonstrations (arrays in README) or a local Minari dataset folder."),
    ],
    out: OutPath = "demos.h5",
    gamma: Annotated[
        float, typer.Option(help="Discount factor of the demonstrated task.", min=0, max=1)
    ] = 0.99,
    l2: Annotated[
        float, typer.Option(help="L2 penalty of the expert's maximum-likelihood fit.", min=0)
    ] = 1e-3,
    n_states: Annotated[
        int | None, typer.Option(help="Number of states (default: one more than the largest index).", min=1)
    ] = None,
    n_actions: Annotated[
        int | None, typer.Option(help="Number of actions (default: one more than the largest index).", min=1)
    ] = None,
    state_features: Annotated[
        str | None,
        typer.Option(
            help="An .npy (S, f) of state features (or an .npz holding state_features): the expert is "
            "fitted linear in them, a smaller policy class than tabular (recommended)."
        ),
    ] = None,
    rbf_per_dim: Annotated[
        int | None,
        typer.Option(
            help="Continuous states: RBF centres per dimension of the fitted policies (default 5, fewer "
            "from 5 dimensions on: at most 1,024 centres, 3 for 6-d states).",
            min=2,
        ),
    ] = None,
    rbf_width: Annotated[
        float | None,
        typer.Option(help="Continuous states: RBF width in scaled units (default 0.5).", min=0),
    ] = None,
    episode_ends: Annotated[
        Literal["absorbed", "truncated"] | None,
        typer.Option(
            help="How every episode ended, where the file has no terminated (nor terminations): "
            "absorbed (a goal, a fall: an absorbing state) or truncated (a time limit). Default: the "
            "lengths tell (several episodes stopping at the longest length are truncated, the "
            "others absorbed); refused where they cannot."
        ),
    ] = None,
    force: Force = False,
) -> None:
    """Your own demonstrations: an .npz of episodes or a Minari dataset (discrete actions, any states).

    Arrays: offsets (N+1,), states (T,), actions (T,); optionally options (T,) and
    option_terminations (T,), rewards (T,), final_states (N,), terminated (N,), n_states,
    n_actions. A Minari dataset folder (recorded with record_infos for option labels: step-info
    keys `option` and `option_terminated`) is read with the minari package (the gym extra).
    Without option labels every step belongs to one option (the CR-IRL case). The
    expert's tabular Boltzmann policies, sigmoid terminations and policy over options are fitted
    to the demonstrations by maximum likelihood and stored in /demos/expert.
    """
    show(
        import_demos(
            path,
            out=out,
            gamma=gamma,
            l2=l2,
            n_states=n_states,
            n_actions=n_actions,
            force=force,
            state_features=state_features,
            rbf_per_dim=rbf_per_dim,
            rbf_width=rbf_width,
            episode_ends=episode_ends,
        ),
        out,
    )
