"""A time-boxed GAIL probe: imitation's GAIL on one task and seed, with the library tutorial's
hyperparameters (docs/tutorials/3_train_gail: PPO batch 64, lr 4e-4, gamma 0.95, 5 epochs, 8
environments; BasicRewardNet with RunningNorm; demo batch 1024, replay 512, 8 discriminator
updates a round) but fewer generator steps than its 800,000. Scored as imitation_bc.py does
(deterministic, reset seeds 0..99, the suite's per-seed normalisation). Prints one JSON line.

    /tmp/peers-venv/bin/python benchmarks/peers/imitation_gail_one.py --task cartpole --seed 10 --steps 200000
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
from imitation.algorithms.adversarial.gail import GAIL
from imitation.data.wrappers import RolloutInfoWrapper
from imitation.rewards.reward_nets import BasicRewardNet
from imitation.util.networks import RunningNorm
from imitation.util.util import make_vec_env
from imitation_bc import TASKS, find_demos, load_trajectories, rollout_policy, suite_rows
from stable_baselines3 import PPO
from stable_baselines3.ppo import MlpPolicy


def main() -> None:
    """Train GAIL for --steps generator steps and print its normalised return."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--task", default="cartpole")
    p.add_argument("--seed", type=int, default=10)
    p.add_argument("--steps", type=int, default=200_000)
    p.add_argument("--suite", action="append", help="benchmarks/suite.py output folders, as imitation_bc's")
    a = p.parse_args()
    torch.set_num_threads(1)
    task, ref = TASKS[a.task], suite_rows()[(a.task, a.seed)]
    expert, random = ref["demos"]["expert_return"], ref["demos"]["random_return"]
    path = find_demos(task, a.seed, expert, a.suite or ["suite"])
    t0 = time.perf_counter()
    venv = make_vec_env(
        task.env_id, rng=np.random.default_rng(a.seed), n_envs=8,
        post_wrappers=[lambda env, _: RolloutInfoWrapper(env)], env_make_kwargs=task.make_kwargs or None,
    )  # fmt: skip
    trajs = load_trajectories(path, task, task.make())
    learner = PPO(env=venv, policy=MlpPolicy, batch_size=64, ent_coef=0.0, learning_rate=4e-4,
                  gamma=0.95, n_epochs=5, seed=a.seed, device="cpu")  # fmt: skip
    reward_net = BasicRewardNet(venv.observation_space, venv.action_space, normalize_input_layer=RunningNorm)
    trainer = GAIL(demonstrations=trajs, demo_batch_size=1024, gen_replay_buffer_capacity=512,
                   n_disc_updates_per_round=8, venv=venv, gen_algo=learner, reward_net=reward_net,
                   allow_variable_horizon=True)  # fmt: skip
    trainer.train(a.steps)
    t1 = time.perf_counter()
    returns = rollout_policy(learner.policy, task)
    mean = float(returns.mean())
    out = {
        "task": a.task, "seed": a.seed, "env": task.env_id, "steps": a.steps, "demos": str(path),
        "return_mean": mean, "normalised": (mean - random) / (expert - random),
        "suite_bc_classifier": ref["conditions"]["bc (classifier)"]["final"],
        "train_seconds": t1 - t0, "rollout_seconds": time.perf_counter() - t1,
    }  # fmt: skip
    print(json.dumps(out))


if __name__ == "__main__":
    main()
