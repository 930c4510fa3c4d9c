"""A transfer suite: the reward recovered on one task, used to train on a changed one (issue 27).

    python3 benchmarks/transfer.py --seeds 10-19 --out transfer-report
    python3 benchmarks/transfer.py --seeds 0 --cases keydoor-door-moved --small --out transfer-smoke

For each case and seed the source task's noisy expert is recorded and run through every default
stage (benchmarks/suite.py's chain, cached per source and seed), and a learner is trained on the
*target* — the source with its start spread over the map, its door, key or lava gap moved, its
slip changed, a longer pole or a weaker engine — scored by the target's own reward and normalised
per seed between a uniformly random policy (0) and the noisy expert planned (or scripted) on the
target (1), as the suite does. Conditions:

- "env reward": the target's own reward (the learner's ceiling);
- "ocr-irl", "control: support" (SQIL's reward, Reddy et al. 2020), "control: negated" (-R),
  "control: log-likelihood" (the fitted expert's log pi-hat): the source's /extend tables;
- "state-only": the recovered table's state-only form r(s) = max_a R(s, a), every action alike
  (`stages.method.support.state_only`: the form AIRL, Fu et al. 2018, argues transfers across
  dynamics);
- "step cost": -1 a step, no reward information at all: where it transfers too, the case needs
  none and says nothing about a reward;
- "bc": the source's empirical policy (tabular) or fitted expert (continuous) rolled out on the
  target without learning.

Tabular targets train SARSA as `evaluate --env` does (5 runs x 200 episodes, the tables as
extended); continuous targets run `ocrirl evaluate --env TARGET` (FQI on the source
demonstrations' transitions and the target's random ones, as a user would) with env reward,
recovered and its two controls, beside BC. Writes OUT/results.json and OUT/report.md.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import gymnasium as gym  # noqa: E402
from _stages import FILES  # noqa: E402
from gymnasium.envs.classic_control import CartPoleEnv, MountainCarEnv  # noqa: E402
from suite import (  # noqa: E402
    SETTINGS,
    fmt,
    mean_se,
    merged_results,
    normalised,
    read_evaluation,
    run_stage,
    seeds_of,
    stage_commands,
)
from suite_tasks import (  # noqa: E402
    TASKS,
    RandomPolicy,
    bc_policy,
    record,
    rollout_returns,
    value_iteration_policy,
)

from schemas.artifact import read_artifact  # noqa: E402
from stages.domains.imported.tabular_env import env_evaluation  # noqa: E402
from stages.learners.sarsa import SarsaConfig  # noqa: E402
from stages.method.support import state_only  # noqa: E402


class LongPoleCartPole(CartPoleEnv):
    """CartPole with a pole twice as long (half-length 1.0 instead of 0.5)."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.length = 1.0
        self.polemass_length = self.masspole * self.length


class WeakMountainCar(MountainCarEnv):
    """MountainCar with an engine 20% weaker (force 0.0008 instead of 0.001)."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.force = 0.0008


TARGET_ENVS = {
    "FrozenLakeFirm-v1": (
        "gymnasium.envs.toy_text:FrozenLakeEnv",
        {"map_name": "4x4", "success_rate": 0.6},
        100,
    ),
    "FrozenLakeIce-v1": (
        "gymnasium.envs.toy_text:FrozenLakeEnv",
        {"map_name": "4x4", "is_slippery": False},
        100,
    ),
    "CliffWalkingSlippery-v1": ("gymnasium.envs.toy_text:CliffWalkingEnv", {"is_slippery": True}, None),
    "TaxiRainy-v4": ("gymnasium.envs.toy_text:TaxiEnv", {"is_rainy": True}, 200),
    "CartPoleLongPole-v1": ("transfer:LongPoleCartPole", {}, 500),
    "MountainCarWeak-v0": ("transfer:WeakMountainCar", {}, 200),
}


def register() -> None:
    for env_id, (entry, kwargs, steps) in TARGET_ENVS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry, kwargs=kwargs, max_episode_steps=steps)


register()


@dataclass(frozen=True)
class Case:
    name: str
    source: str  # a suite task (suite_tasks.TASKS)
    target: str  # a gymnasium id (with its module prefix where the id is this suite's)
    change: str


CASES = {
    c.name: c
    for c in (
        Case("keydoor-anywhere", "keydoor", "gridworlds:KeyDoorAnywhere-v0", "start anywhere in the map"),
        Case("keydoor-door-moved", "keydoor", "gridworlds:KeyDoorDoorMoved-v0", "the door one row up"),
        Case("keydoor-key-moved", "keydoor", "gridworlds:KeyDoorKeyMoved-v0", "the door and the key moved"),
        Case("keydoor-slippery", "keydoor", "gridworlds:KeyDoorSlippery-v0", "forward fails 20% of the time"),
        Case("lava-anywhere", "lavacorridor", "gridworlds:LavaCorridorAnywhere-v0", "start anywhere"),
        Case("lava-gap-moved", "lavacorridor", "gridworlds:LavaCorridorMoved-v0", "the lava strip moved"),
        Case("tworooms-anywhere", "tworooms", "gridworlds:TwoRoomsAnywhere-v0", "start anywhere"),
        Case("frozenlake-firm", "frozenlake", "FrozenLakeFirm-v1", "a move succeeds 60%, not 1/3"),
        Case("frozenlake-ice", "frozenlake", "FrozenLakeIce-v1", "not slippery"),
        Case("cliffwalking-slippery", "cliffwalking", "CliffWalkingSlippery-v1", "slippery"),
        Case("taxi-rainy", "taxi", "TaxiRainy-v4", "rain: a move slips sideways 20%"),
        Case("cartpole-long-pole", "cartpole", "transfer:CartPoleLongPole-v1", "a pole twice as long"),
        Case("mountaincar-weak", "mountaincar", "transfer:MountainCarWeak-v0", "an engine 20% weaker"),
    )
}
STEP_COST = "step cost"
STATE_ONLY = "state-only"


@dataclass(frozen=True)
class Settings:
    noise: float = 0.1
    runs: int = 5
    episodes: int = 200
    continuous_runs: int = 2
    iterations: int = 10
    samples: int | None = None
    rollouts: int = 5


SMALL = Settings(runs=1, episodes=30, continuous_runs=1, iterations=3, samples=1000, rollouts=3)


class NoisyPolicy:
    """A deterministic expert (observation -> action) taking a uniformly random action with
    probability `noise`, batched for `rollout_returns`."""

    def __init__(self, act, n_actions: int, noise: float) -> None:
        self.expert, self.n_actions, self.noise = act, n_actions, noise

    def start(self, n: int, rng: np.random.Generator) -> None:
        """Nothing to remember between steps."""

    def act(self, states: np.ndarray, idx: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        greedy = np.array([self.expert(s) for s in states])
        random = rng.integers(self.n_actions, size=len(idx))
        return np.where(rng.random(len(idx)) < self.noise, random, greedy)


def target_task(case: Case):
    """The source's Task with the target's environment (its expert planned there)."""
    from dataclasses import replace

    return replace(TASKS[case.source], env_id=case.target, make_kwargs={})


def target_expert(case: Case):
    """The expert on the target: planned on its table (tabular) or the source's script."""
    task = target_task(case)
    env = task.make()
    if task.tabular:
        policy = value_iteration_policy(env.unwrapped)
        act = lambda s: int(policy[int(s)])  # noqa: E731
    else:
        act = TASKS[case.source].expert(env).act
    n = int(env.action_space.n)
    env.close()
    return act, n


def source_chain(case: Case, seed: int, out: Path, settings: Settings, timeout: float | None) -> dict:
    """Record the source's demonstrations and run every default stage up to extend, once per
    (source, seed): the folder, the recording, and the failed stage if any."""
    task = TASKS[case.source]
    folder = out / "sources" / task.name / f"seed-{seed}"
    done = folder / "chain.json"
    if done.exists():
        return json.loads(done.read_text())
    folder.mkdir(parents=True, exist_ok=True)
    rec = record(task, seed, folder, episodes=task.episodes, noise=settings.noise)
    result: dict = {"folder": str(folder), "record": rec, "failed": None, "errors": {}}
    for stage, args in stage_commands(task, folder, rec, seed, SETTINGS, None, {}):
        if stage == "evaluate":  # the source's own evaluation is the suite's, not this one's
            break
        status = run_stage(args, folder / f"{stage}.log", timeout=timeout, memory_gib=None)
        if not status["ok"]:
            result["failed"], result["errors"][stage] = stage, status["error"]
            break
    done.write_text(json.dumps(result))
    return result


def tabular_conditions(model: Path) -> tuple[list[tuple[str, np.ndarray]], dict[str, np.ndarray]]:
    """(label, (S, A) table) of every condition the source's model trains on the target, and the
    source's demonstrated endings (S,) bool by the label of each table that pays for the others
    (every one but the step cost, which knows nothing of the demonstrations)."""
    ext = read_artifact(model)["extend"]
    tables = [("ocr-irl", ext["reward"])]
    tables += [(f"control: {c}", ext[f"controls/{c}"]) for c in ext.info["controls"]]
    tables.append((STATE_ONLY, state_only(ext["reward"])))
    ends = {label: ext["ends"] for label, _ in tables} if "ends" in ext.arrays else {}
    tables.append((STEP_COST, np.full_like(ext["reward"], -1.0)))
    return tables, ends


def run_case(case: Case, seed: int, out: Path, settings: Settings, timeout: float | None) -> dict:
    result: dict = {"case": case.name, "source": case.source, "target": case.target, "seed": seed}
    chain = source_chain(case, seed, out, settings, timeout)
    if chain["failed"]:
        return result | {"failed": chain["failed"], "error": chain["errors"]}
    folder = Path(chain["folder"])
    task = target_task(case)
    rng = np.random.default_rng([seed, 2])
    seeds = chain["record"]["reset_seeds"]
    act, n_actions = target_expert(case)
    r_expert = float(rollout_returns(task, NoisyPolicy(act, n_actions, settings.noise), seeds, rng).mean())
    r_random = float(rollout_returns(task, RandomPolicy(n_actions), seeds, rng).mean())
    r_bc = float(rollout_returns(task, bc_policy(folder / FILES["demos"]), seeds, rng).mean())
    if task.tabular:
        config = SarsaConfig(runs=settings.runs, episodes=settings.episodes)
        tables, ends = tabular_conditions(folder / FILES["extend"])
        arrays, info = env_evaluation(
            case.target, tables, config, seed=seed, progress=lambda *a: None, rescale=False, ends=ends
        )
        labels, returns = info["labels"], arrays["returns"]
    else:
        evaluation = folder / f"transfer-{case.name}.h5"
        args = ["evaluate", "--in", str(folder / FILES["extend"]), "--out", str(evaluation), "--force"]
        args += ["--env", case.target, "--seed", str(seed), "--runs", str(settings.continuous_runs)]
        args += ["--iterations", str(settings.iterations), "--rollouts", str(settings.rollouts)]
        if settings.samples is not None:
            args += ["--samples", str(settings.samples)]
        status = run_stage(args, folder / f"transfer-{case.name}.log", timeout=timeout, memory_gib=None)
        if not status["ok"]:
            return result | {"failed": "evaluate", "error": status["error"]}
        labels, returns, _ = read_evaluation(evaluation)
    tail = max(1, returns.shape[2] // 10)
    final = returns[:, :, -tail:].mean(axis=(1, 2))
    mean = returns.mean(axis=(1, 2))
    scores = {
        lab: {
            "final": float(normalised(final[i], r_random, r_expert)),
            "mean": float(normalised(mean[i], r_random, r_expert)),
        }
        for i, lab in enumerate(labels)
    }
    bc = float(normalised(r_bc, r_random, r_expert))
    scores["bc"] = {"final": bc, "mean": bc}
    print(
        f"{case.name} seed {seed}: " + ", ".join(f"{k} {v['final']:.2f}" for k, v in scores.items()),
        flush=True,
    )
    return result | {
        "failed": None,
        "expert_return": r_expert,
        "random_return": r_random,
        "conditions": scores,
    }


def summarise(results: list[dict]) -> dict:
    """Per case: each condition's normalised final return and mean over training over the seeds,
    the recovered reward minus each other condition (per-seed differences), the failures."""
    summary = {}
    for name in dict.fromkeys(r["case"] for r in results):
        mine = [r for r in results if r["case"] == name]
        rows = [r for r in mine if not r["failed"]]
        labels = list(dict.fromkeys(lab for r in rows for lab in r["conditions"]))

        def stat(f, lab, rows=rows):
            return {k: mean_se([f(r["conditions"], lab, k) for r in rows]) for k in ("final", "mean")}

        summary[name] = {
            "source": CASES[name].source,
            "target": CASES[name].target,
            "change": CASES[name].change,
            "failures": [(r["seed"], r["failed"], r.get("error")) for r in mine if r["failed"]],
            "conditions": {lab: stat(lambda c, lab, k: c[lab][k], lab) for lab in labels},
            "recovered_minus": {
                lab: stat(lambda c, lab, k: c["ocr-irl"][k] - c[lab][k], lab)
                for lab in labels
                if lab != "ocr-irl"
            },
        }
    return summary


OVERVIEW = ("control: support", "control: negated", "control: log-likelihood", STATE_ONLY, STEP_COST, "bc")


def overview(summary: dict) -> list[str]:
    """One row per case: the target's own reward and the recovered reward (final), and the
    recovered reward minus each other condition (final, ± s.e. over seeds)."""
    head = "| case | env reward | ocr-irl | " + " | ".join(f"− {lab}" for lab in OVERVIEW) + " |"
    out = [
        "Final normalised return on the target, and ocr-irl minus each other condition:",
        "",
        head,
        "|" + " --- |" * (3 + len(OVERVIEW)),
    ]
    for name, s in summary.items():
        c, d = s["conditions"], s["recovered_minus"]
        cells = [fmt(c[lab]["final"]) if lab in c else "—" for lab in ("env reward", "ocr-irl")]
        cells += [fmt(d[lab]["final"]) if lab in d else "—" for lab in OVERVIEW]
        out.append(f"| {name} | " + " | ".join(cells) + " |")
    return [*out, ""]


def merge(folders: list[str], out: Path) -> None:
    """One report of several runs' results.json, in case order, the first (case, seed) kept."""
    settings, results = merged_results(folders, "case", list(CASES))
    seeds = sorted({r["seed"] for r in results})
    summary = summarise(results)
    blob = {"settings": settings, "seeds": seeds, "results": results, "summary": summary}
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(blob, indent=1, default=str))
    (out / "report.md").write_text(markdown(summary, Settings(**settings), seeds))
    print(f"{out / 'results.json'}, {out / 'report.md'}")


def markdown(summary: dict, settings: Settings, seeds: list[int]) -> str:
    out = [
        f"# Transfer: the source's reward on a changed target, seeds {seeds[0]}–{seeds[-1]} ({len(seeds)})",
        "",
        "Normalised return on the target, (R − R_random) / (R_expert − R_random) per seed with the "
        "noisy expert planned (or scripted) on the target; mean ± s.e. over seeds; final: the last "
        f"10% of training. Settings: {json.dumps(settings.__dict__)}.",
        "",
    ]
    out += overview(summary)
    for name, s in summary.items():
        out += [f"## {name}: {s['source']} → {s['target']} ({s['change']})", ""]
        out += [
            "| condition | final | mean over training | ocr-irl minus it (final) |",
            "| --- | --- | --- | --- |",
        ]
        for lab, c in s["conditions"].items():
            diff = fmt(s["recovered_minus"][lab]["final"]) if lab in s["recovered_minus"] else ""
            out.append(f"| {lab} | {fmt(c['final'])} | {fmt(c['mean'])} | {diff} |")
        if s["failures"]:
            out += ["", *[f"- seed {seed}: {stage} failed: `{err}`" for seed, stage, err in s["failures"]]]
        out.append("")
    return "\n".join(out)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", default="10-19")
    parser.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)}")
    parser.add_argument("--out", default="transfer")
    parser.add_argument("--small", action="store_true", help="smoke-run sizes")
    parser.add_argument("--timeout", type=float, help="seconds before a stage is stopped (a failure)")
    parser.add_argument(
        "--merge",
        nargs="+",
        metavar="FOLDER",
        help="write OUT's results.json and report.md from these runs' results.json instead of running "
        "(the first run of a case and seed wins): a transfer suite split over several processes",
    )
    args = parser.parse_args()
    if args.merge:
        merge(args.merge, Path(args.out))
        return
    unknown = [c for c in args.cases.split(",") if c not in CASES]
    if unknown:
        parser.error(f"unknown case(s) {', '.join(unknown)}: choose from {', '.join(CASES)}")
    settings = SMALL if args.small else Settings()
    seeds, out = seeds_of(args.seeds), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for name in args.cases.split(","):
        for seed in seeds:
            results.append(run_case(CASES[name], seed, out, settings, args.timeout))
            summary = summarise(results)
            blob = {"settings": settings.__dict__, "seeds": seeds, "results": results, "summary": summary}
            (out / "results.json").write_text(json.dumps(blob, indent=1, default=str))
            (out / "report.md").write_text(markdown(summary, settings, seeds))
    print(f"{out / 'results.json'}, {out / 'report.md'}")


if __name__ == "__main__":
    main()
