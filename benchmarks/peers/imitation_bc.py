"""Peer rows for the gymnasium suite: the `imitation` library's behavioural cloning (BC).

Runs in its own environment (benchmarks/peers/requirements.txt: imitation 1.0.1, gymnasium 0.29.1,
stable-baselines3 2.2.1), because imitation pins gymnasium 0.29 and the project needs 1.x. For each
task and seed it reads the demonstrations the suite recorded and imported (`demos.h5`, group
`demos`: `offsets`, `state`, `action`, `final_state`, `reward`; read with h5py), trains
`imitation.algorithms.bc.BC` with the library's defaults (its default policy, FeedForward32Policy,
a 32x32 MLP actor-critic; Adam, batch 32, ent_weight 1e-3, l2_weight 0) for a fixed number of
epochs, rolls the trained policy out deterministically for 100 episodes (reset seeds 0..99, the
environment's own time limit, 1000 steps where it has none, as the suite's `Task.make`) and
normalises the mean return by the suite's per-seed expert and random returns
(docs/reproduction/suite/results.json). Writes OUT/results.json and OUT/report.md.

    /tmp/peers-venv/bin/python benchmarks/peers/imitation_bc.py --seeds 10-19 --out OUT
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import h5py  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from imitation.algorithms import bc  # noqa: E402
from imitation.data import rollout, types  # noqa: E402
from imitation.util import logger as imit_logger  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]
import gridworlds  # noqa: E402,F401  (registers gridworlds:NAME-v0 under this gymnasium)

if "float_" not in np.__dict__:  # gymnasium 0.29.1's Acrobot calls np.float_, gone in NumPy 2
    setattr(np, "float_", np.float64)  # noqa: B010 (an attribute NumPy 2 no longer defines)

MAX_STEPS = 1000  # suite_tasks.MAX_STEPS: the cap of an environment without a time limit
EPISODES = 100  # evaluation episodes, reset seeds 0..EPISODES-1
SUITE_RESULTS = ROOT / "docs" / "reproduction" / "suite" / "results.json"
SUITE_FOLDERS = ("suite",)  # benchmarks/suite.py's default --out


@dataclass(frozen=True)
class PeerTask:
    """A suite task as gymnasium 0.29 has it: its id here, the suite's id and make kwargs."""

    name: str
    env_id: str
    suite_env_id: str
    tabular: bool
    make_kwargs: dict = field(default_factory=dict)

    def make(self) -> gym.Env:
        """The environment, capped at MAX_STEPS when gymnasium gives it no time limit."""
        env = gym.make(self.env_id, **self.make_kwargs)
        if env.spec is None or env.spec.max_episode_steps is None:
            env = gym.wrappers.TimeLimit(env, max_episode_steps=MAX_STEPS)
        return env


TASKS: dict[str, PeerTask] = {
    t.name: t
    for t in (
        PeerTask(
            "frozenlake", "FrozenLake-v1", "FrozenLake-v1", True, {"map_name": "4x4", "is_slippery": True}
        ),
        PeerTask("taxi", "Taxi-v3", "Taxi-v4", True),  # 0.29 has no Taxi-v4 (same P table, checked)
        PeerTask("cliffwalking", "CliffWalking-v0", "CliffWalking-v1", True),  # same P table, checked
        PeerTask("tworooms", "gridworlds:TwoRooms-v0", "gridworlds:TwoRooms-v0", True),
        PeerTask("keydoor", "gridworlds:KeyDoor-v0", "gridworlds:KeyDoor-v0", True),
        PeerTask("lavacorridor", "gridworlds:LavaCorridor-v0", "gridworlds:LavaCorridor-v0", True),
        PeerTask("mountaincar", "MountainCar-v0", "MountainCar-v0", False),
        PeerTask("acrobot", "Acrobot-v1", "Acrobot-v1", False),
        PeerTask("cartpole", "CartPole-v1", "CartPole-v1", False),
    )
}  # fmt: skip


def suite_rows() -> dict[tuple[str, int], dict]:
    """The suite's result per (task, seed) from its results.json."""
    rows = json.loads(SUITE_RESULTS.read_text())["results"]
    return {(r["task"], int(r["seed"])): r for r in rows}


def episode_returns(path: Path) -> np.ndarray:
    """(episodes,) undiscounted returns stored in a demos.h5 (its `reward` per step)."""
    with h5py.File(path, "r") as f:
        g = f["demos"]
        off, rew = g["offsets"][()], g["reward"][()]
    return np.add.reduceat(rew, off[:-1]) if len(rew) else np.zeros(len(off) - 1)


def find_demos(task: PeerTask, seed: int, expert_return: float, folders: list[str]) -> Path:
    """The demos.h5 of (task, seed), in the first of the suite's output `folders` whose file has
    the suite's expert return as its mean episode return (a suite run several times, or joined
    by --merge: only the run its results.json reports counts)."""
    for root in folders:
        path = Path(root) / task.name / f"seed-{seed}" / "demos.h5"
        if path.exists() and abs(float(episode_returns(path).mean()) - expert_return) < 1e-9:
            return path
    raise FileNotFoundError(f"no demos.h5 of {task.name} seed {seed} with mean return {expert_return}")


def load_trajectories(path: Path, task: PeerTask, env: gym.Env) -> list[types.Trajectory]:
    """The demonstrations as imitation Trajectories: obs is each episode's states and its final
    state (Discrete indices as int64 for tabular tasks, float32 vectors otherwise)."""
    dtype = np.int64 if task.tabular else env.observation_space.dtype
    with h5py.File(path, "r") as f:
        g = f["demos"]
        off, state, action, final = (g[k][()] for k in ("offsets", "state", "action", "final_state"))
    trajs = []
    for i in range(len(off) - 1):
        obs = np.concatenate([state[off[i] : off[i + 1]], final[i : i + 1]]).astype(dtype)
        trajs.append(
            types.Trajectory(
                obs=obs, acts=action[off[i] : off[i + 1]].astype(np.int64), infos=None, terminal=True
            )
        )
    return trajs


def train_bc(trajs: list[types.Trajectory], env: gym.Env, seed: int, epochs: int) -> bc.BC:
    """imitation's BC with its defaults, trained for `epochs` passes over the transitions."""
    torch.manual_seed(seed)
    trainer = bc.BC(
        observation_space=env.observation_space,
        action_space=env.action_space,
        demonstrations=rollout.flatten_trajectories(trajs),
        rng=np.random.default_rng(seed),
        device="cpu",
        custom_logger=imit_logger.configure(folder=None, format_strs=[]),
    )
    trainer.train(n_epochs=epochs, progress_bar=False)
    return trainer


def rollout_policy(policy, task: PeerTask, episodes: int = EPISODES) -> np.ndarray:
    """(episodes,) undiscounted returns of the deterministic policy, episode i reset with seed i,
    the episodes stepped together (one batched `predict` a step), each to its end or MAX_STEPS."""
    envs = [task.make() for _ in range(episodes)]
    obs = [env.reset(seed=i)[0] for i, env in enumerate(envs)]
    returns, alive = np.zeros(episodes), np.ones(episodes, bool)
    for _ in range(MAX_STEPS):
        idx = np.flatnonzero(alive)
        if not len(idx):
            break
        batch = np.array([obs[i] for i in idx])
        acts, _ = policy.predict(batch, deterministic=True)
        for i, a in zip(idx, acts, strict=True):
            obs[i], r, terminated, truncated, _ = envs[i].step(int(a))
            returns[i] += float(r)
            alive[i] = not (terminated or truncated)
    for env in envs:
        env.close()
    return returns


def mean_se(x: list[float]) -> tuple[float, float, int]:
    """Mean, standard error (ddof 1; nan for one value) and count."""
    a = np.asarray(x, float)
    se = float(a.std(ddof=1) / np.sqrt(len(a))) if len(a) > 1 else float("nan")
    return float(a.mean()), se, len(a)


def summarise(rows: list[dict]) -> dict[str, dict]:
    """Per task: imitation BC's and the suite's BC rows' normalised returns over seeds."""
    out: dict[str, dict] = {}
    for name in TASKS:
        mine = [r for r in rows if r["task"] == name]
        if mine:
            out[name] = {
                key: dict(zip(("mean", "se", "n"), mean_se([r[key] for r in mine]), strict=True))
                for key in ("imitation_bc", "suite_bc_classifier", "suite_bc")
            } | {"seeds": [r["seed"] for r in mine]}
    return out


def report(summary: dict[str, dict], settings: dict) -> str:
    """The markdown table of the summary."""

    def cell(s: dict) -> str:
        return f"{s['mean']:.3f} ± {s['se']:.3f}"

    v = settings["versions"]
    lines = [
        "# imitation BC beside the suite's BC",
        "",
        f"imitation {v['imitation']}, gymnasium {v['gymnasium']}, "
        f"stable-baselines3 {v['stable_baselines3']}, torch {v['torch']}. "
        f"BC defaults (FeedForward32Policy, Adam, batch 32), {settings['epochs']} epochs, deterministic "
        f"rollouts, {EPISODES} episodes (reset seeds 0..{EPISODES - 1}). Normalised return "
        "(R − R_random) / (R_expert − R_random) with the suite's per-seed R_expert and R_random; "
        "mean ± s.e. over seeds. Suite rows from docs/reproduction/suite/results.json ('final').",
        "",
        "| task | imitation BC | suite bc (classifier) | suite bc | seeds |",
        "|---|---|---|---|---|",
    ]
    for name, s in summary.items():
        seeds = s["seeds"]
        span = f"{min(seeds)}–{max(seeds)} ({len(seeds)})"
        lines.append(
            f"| {name} | {cell(s['imitation_bc'])} | {cell(s['suite_bc_classifier'])} "
            f"| {cell(s['suite_bc'])} | {span} |"
        )
    return "\n".join(lines) + "\n"


def seeds_of(text: str) -> list[int]:
    """'10-19' or '10,12' -> the list of seeds."""
    if "-" in text:
        lo, hi = map(int, text.split("-"))
        return list(range(lo, hi + 1))
    return [int(s) for s in text.split(",")]


def main() -> None:
    """Train and roll out imitation BC per task and seed; write results.json and report.md after
    every (task, seed), so that a run cut short keeps what it finished."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--tasks", default=",".join(TASKS))
    p.add_argument("--seeds", default="10-19")
    p.add_argument("--epochs", type=int, default=50)
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent)
    p.add_argument(
        "--resume", action="store_true", help="keep OUT/results.json's rows, skip their (task, seed)"
    )
    p.add_argument(
        "--suite",
        action="append",
        help="an output folder of benchmarks/suite.py holding TASK/seed-N/demos.h5 (repeat for "
        "several runs; default: suite)",
    )
    a = p.parse_args()
    torch.set_num_threads(1)
    import imitation
    import stable_baselines3

    settings = {
        "epochs": a.epochs,
        "episodes": EPISODES,
        "reset_seeds": f"0..{EPISODES - 1}",
        "max_steps": MAX_STEPS,
        "versions": {
            "imitation": imitation.__version__,
            "gymnasium": gym.__version__,
            "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__,
            "numpy": np.__version__,
        },
    }
    suite = suite_rows()
    rows: list[dict] = []
    if a.resume and (a.out / "results.json").exists():
        old = json.loads((a.out / "results.json").read_text())
        if old["settings"] != settings:
            raise SystemExit("--resume: OUT/results.json has other settings")
        rows = old["results"]
    done = {(r["task"], r["seed"]) for r in rows}
    a.out.mkdir(parents=True, exist_ok=True)
    for name in a.tasks.split(","):
        task = TASKS[name]
        for seed in seeds_of(a.seeds):
            if (name, seed) in done:
                continue
            ref = suite[(name, seed)]
            expert, random = ref["demos"]["expert_return"], ref["demos"]["random_return"]
            path = find_demos(task, seed, expert, a.suite or list(SUITE_FOLDERS))
            env = task.make()
            t0 = time.perf_counter()
            trajs = load_trajectories(path, task, env)
            trainer = train_bc(trajs, env, seed, a.epochs)
            t1 = time.perf_counter()
            returns = rollout_policy(trainer.policy, task)
            t2 = time.perf_counter()
            cond = ref["conditions"]
            row = {
                "task": name,
                "env": task.env_id,
                "suite_env": task.suite_env_id,
                "seed": seed,
                "demos": str(path),
                "transitions": int(sum(len(t.acts) for t in trajs)),
                "expert_return": expert,
                "random_return": random,
                "return_mean": float(returns.mean()),
                "returns": returns.tolist(),
                "imitation_bc": (float(returns.mean()) - random) / (expert - random),
                "suite_bc_classifier": cond["bc (classifier)"]["final"],
                "suite_bc": cond["bc"]["final"],
                "train_seconds": t1 - t0,
                "rollout_seconds": t2 - t1,
            }
            rows.append(row)
            print(
                f"{name} seed {seed}: return {row['return_mean']:.3f}, normalised {row['imitation_bc']:.3f} "
                f"(suite classifier {row['suite_bc_classifier']:.3f}); "
                f"train {t1 - t0:.1f} s, rollout {t2 - t1:.1f} s",
                flush=True,
            )
            summary = summarise(rows)
            (a.out / "results.json").write_text(
                json.dumps({"settings": settings, "summary": summary, "results": rows}, indent=1)
            )
            (a.out / "report.md").write_text(report(summary, settings))


if __name__ == "__main__":
    main()
