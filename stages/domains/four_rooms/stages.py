"""Four rooms' stages: the option-critic expert's demonstrations and the SARSA evaluation."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from stages.common.arrays import Arrays, Progress, no_progress
from stages.common.parallel import parallel_map
from stages.domains.four_rooms.option_critic import LearnedOptions, OptionCriticConfig, learn_options
from stages.domains.four_rooms.world import FourRooms
from stages.learners.contrasts import ConditionRecord, contrasts
from stages.learners.rollouts import call_and_return
from stages.learners.sarsa import Condition, SarsaConfig, rescale_to_default, sarsa_conditions
from stages.method.expert import OptionModel, tabular_expert

EXPERT_TEMPERATURE = 0.01  # option-critic's intra-option temperature (SPEC section 7)


EXPERT_TEMPERATURE_OMEGA = 0.01  # and of its Boltzmann policy over options


def demos_four_rooms(
    env: FourRooms,
    options: LearnedOptions,
    *,
    episodes: int,
    max_steps: int,
    rng: np.random.Generator,
    noise: float = 0.0,
) -> tuple[Arrays, dict]:
    """Call-and-return demonstrations of the option-critic expert."""
    expert = tabular_expert(
        options.theta,
        options.vartheta,
        options.q_omega,
        temperature=EXPERT_TEMPERATURE,
        temperature_omega=EXPERT_TEMPERATURE_OMEGA,
    )
    demos = call_and_return(
        env,
        pi=expert.pi,
        beta=expert.beta,
        pi_omega=expert.pi_omega,
        n_episodes=episodes,
        max_steps=max_steps,
        rng=rng,
        noise=noise,
    )
    arrays = demos.as_arrays()
    arrays |= {
        "expert/theta": options.theta,
        "expert/vartheta": options.vartheta,
        "expert/q_omega": options.q_omega,
    }
    info = {
        "domain": {
            "name": "four-rooms",
            "goal": list(env.goal),
            "slip": env.slip,
            "gamma": env.gamma,
            "n_states": env.n_states,
            "n_actions": env.n_actions,
        },
        "expert": {
            "policy": "tabular-boltzmann",
            "temperature": EXPERT_TEMPERATURE,
            "termination": "tabular-sigmoid",
            "policy_over_options": "boltzmann-over-q-omega",
            "temperature_omega": EXPERT_TEMPERATURE_OMEGA,
            "n_options": int(options.theta.shape[0]),
        },
        "terminations_recorded": True,
        "noise": noise,
        "n_trajectories": demos.n_trajectories,
        "n_steps": int(len(demos.state)),
        "mean_length": float(demos.lengths.mean()),
        "absorbed": int(demos.absorbed.sum()),
    }
    return arrays, info


def expert_from_demos(arrays: Arrays, info: dict) -> OptionModel:
    e = info["expert"]
    return tabular_expert(
        arrays["expert/theta"],
        arrays["expert/vartheta"],
        arrays["expert/q_omega"],
        temperature=e["temperature"],
        temperature_omega=e["temperature_omega"],
    )


def env_from_demos(info: dict) -> FourRooms:
    d = info["domain"]
    return FourRooms(goal=tuple(d["goal"]), slip=d["slip"], gamma=d["gamma"])


def evaluate_four_rooms(
    env: FourRooms,
    rewards: list[tuple[str, np.ndarray]],
    config: SarsaConfig,
    *,
    seed: int,
    bc: np.ndarray | None = None,
    transfer_alphas: list[float] | None = None,
    jobs: int = 1,
    cluster: str | None = None,
    progress: Progress = no_progress,
) -> tuple[Arrays, dict]:
    """SARSA learning curves under the default reward and each (rescaled) recovered reward.

    rewards: (label, (S, A) merged reward) pairs, each mapped onto [-1, 0] before training. With
    `transfer_alphas` the goal moves to a random cell of the lower-right room in each run (the same
    cells for every reward) and each reward is trained as `(1 - alpha) R_default + alpha R` for
    every alpha (paper section 7.1). `bc` (S, A): the empirical expert policy, followed without
    learning, as a reference. Every condition draws from its own seed stream and the conditions go
    to `jobs` processes or to the Dask cluster at `cluster` (`stages.common.parallel`): the results are
    the same either way.
    """
    transfer = transfer_alphas is not None
    goal_seed, condition_seed, bc_seed = np.random.SeedSequence(seed).spawn(3)
    goals = None
    if transfer:
        goals = np.random.default_rng(goal_seed).choice(env.transfer_goals, size=config.runs)
        default_tables = np.stack([env.default_reward_for(int(g)) for g in goals])  # (R, S, A)
    conditions: list[tuple[str, np.ndarray | None]] = [("default", None)]
    records = [ConditionRecord("default", own=True)]  # what each condition trains on, for the contrasts
    rescaled_tables, rescale_info = [], {}
    for i, (label, table) in enumerate(rewards):
        rescaled, lo, hi = rescale_to_default(table)
        rescaled_tables.append(rescaled)
        rescale_info[label] = {"from_min": lo, "from_max": hi, "to_min": -1.0, "to_max": 0.0}
        if transfer:
            for alpha in transfer_alphas:
                conditions.append(
                    (f"{label} alpha={alpha:g}", (1 - alpha) * default_tables + alpha * rescaled[None])
                )
                records.append(ConditionRecord(conditions[-1][0], recovered=i == 0, mix=f"{alpha:g}"))
        else:
            conditions.append((label, rescaled))
            records.append(ConditionRecord(label, recovered=i == 0))
    tasks = [
        (env, table, config, stream, goals, None)
        for (_, table), stream in zip(conditions, condition_seed.spawn(len(conditions)), strict=True)
    ]
    if bc is not None:
        follow = SarsaConfig(
            runs=config.runs,
            episodes=config.episodes,
            alpha=0.0,
            temperature=1.0,
            gamma=config.gamma,
            max_steps=config.max_steps,
        )
        # first: following BC never learns to shorten its episodes, the longest task by far, so
        # started first it runs beside the others instead of after them (the same results)
        tasks.insert(0, (env, None, follow, bc_seed, goals, np.log(np.maximum(bc, 1e-300))))
    returns, steps = [], []
    groups = condition_groups(len(tasks), jobs=jobs, cluster=cluster, first_alone=bc is not None)
    batches, finished = [[tasks[i] for i in g] for g in groups], 0
    if len(batches) == 1 and not cluster:  # in this process: progress from inside the batch, by episodes
        results = [_sarsa_group(batches[0], progress=progress)]
    else:  # progress by batches done
        results = parallel_map(_sarsa_group, batches, jobs=jobs, cluster=cluster)
    for group in results:
        for r, st in group:
            returns.append(r)
            steps.append(st)
        finished += len(group)
        progress(finished / len(tasks), f"{finished}/{len(tasks)} conditions")
    order = np.argsort(np.concatenate(groups), kind="stable")  # back to the order of the tasks
    returns, steps = [returns[i] for i in order], [steps[i] for i in order]
    bc_ret = returns.pop(0) if bc is not None else None
    if bc is not None:
        steps.pop(0)
    ret = np.stack(returns)
    labels = [label for label, _ in conditions]
    arrays = {
        "returns": ret,
        "steps": np.stack(steps),
        "mean": ret.mean(axis=1),
        "std": ret.std(axis=1),
        "training_rewards": np.stack([env.default_reward_table(), *rescaled_tables]),
    }
    tail = max(1, config.episodes // 10)
    info = {
        "labels": labels,
        "rescale": rescale_info,
        "transfer": transfer,
        "transfer_alphas": transfer_alphas or [],
        "goals": [] if goals is None else goals.tolist(),
        "final_mean_return": {lab: float(ret[i, :, -tail:].mean()) for i, lab in enumerate(labels)},
        "area_under_curve": {lab: float(ret[i].mean()) for i, lab in enumerate(labels)},
    }
    info["contrasts"] = contrasts(ret, records)
    if bc_ret is not None:
        arrays["bc_returns"] = bc_ret
        info["bc_mean_return"] = float(bc_ret.mean())
    return arrays, info


def condition_groups(n: int, *, jobs: int, cluster: str | None, first_alone: bool) -> list[list[int]]:
    """How the n conditions of an evaluation are batched (`_sarsa_group`; the results do not
    depend on it): on a cluster one per task; here one batch per process, the first condition
    (following BC, the longest) alone in its own when there are several processes."""
    if cluster:
        return [[i] for i in range(n)]
    if jobs <= 1 or n <= 1:
        return [list(range(n))]
    head = [[0]] if first_alone else []
    rest = list(range(len(head), n))
    k = max(1, jobs - len(head))
    return head + [g for g in (rest[i::k] for i in range(k)) if g]


def _sarsa_group(tasks: list[tuple], progress: Progress | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """Evaluation conditions (training rewards, or BC with q0) run together, each from its own
    seed stream (`stages.learners.sarsa.sarsa_conditions`: the same results as one at a time)."""
    env = tasks[0][0]
    return sarsa_conditions(
        env,
        [
            Condition(table, config, np.random.default_rng(stream), goals, q0)
            for _, table, config, stream, goals, q0 in tasks
        ],
        progress=progress,
    )


def demonstrations_of_seed(
    env: FourRooms,
    *,
    seed: int,
    learn: bool,
    oc_episodes: int,
    shipped: Callable[[], tuple[LearnedOptions, dict]],
    episodes: int,
    max_steps: int,
    noise: float,
    progress: Progress = no_progress,
) -> tuple[Arrays, dict, LearnedOptions, dict]:
    """`ocrirl demos four-rooms`: the expert's options, learned by option-critic from the seed's
    first stream (`learn`) or the shipped ones (`shipped()`, the command line reads the file),
    then the demonstrations from its second stream. Returns the arrays and info of /demos, the
    options and their provenance."""
    options_seed, demos_seed = np.random.SeedSequence(seed).spawn(2)
    if learn:
        options = learn_options(
            env, OptionCriticConfig(episodes=oc_episodes), np.random.default_rng(options_seed)
        )
        provenance = {
            "command": f"ocrirl demos four-rooms --learn-options --oc-episodes {oc_episodes} --seed {seed}",
            "seed": seed,
            "oc_episodes": oc_episodes,
        }
    else:
        options, provenance = shipped()
    progress(0.5)
    arrays, info = demos_four_rooms(
        env,
        options,
        episodes=episodes,
        max_steps=max_steps,
        rng=np.random.default_rng(demos_seed),
        noise=noise,
    )
    info["options"] = provenance | {"source": "learned" if learn else "shipped"}
    return arrays, info, options, provenance
