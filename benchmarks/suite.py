"""A benchmark suite of gymnasium tasks, run through `ocrirl` as a new user would: every default.

    python3 benchmarks/suite.py --seeds 0-9 --out suite-dev        # for choosing defaults
    python3 benchmarks/suite.py --seeds 10-19 --out suite-report   # for the report
    python3 benchmarks/suite.py --seeds 0 --tasks taxi,cartpole --small --out suite-smoke

For each task (benchmarks/suite_tasks.py) and seed: noisy expert demonstrations recorded with
Minari's DataCollector, then the command line in one child process per stage, with this
checkout's code first on the path:

    ocrirl demos import DATASET [--state-features F] --out demos.h5
    ocrirl phase1 / phase2 / select / extend   (defaults)
    ocrirl evaluate --in model.h5 --out eval.h5 --env ENV_ID --seed SEED --runs R
                    (tabular: SARSA, --episodes E; continuous: FQI, --iterations I)

A stage that fails is a result: its exit code and the last line it wrote to standard error are
recorded, and the suite goes on with the next task (the stage's whole standard error is kept in
STAGE.log beside its artifacts).

Scores. Every return is normalised per seed, (R - R_random) / (R_expert - R_random): R_expert is
the mean return of the noisy demonstrator over the seed's own demonstration episodes, R_random
the mean return of a uniformly random policy over the same number of episodes with the same reset
seeds (each cut at 1000 steps, evaluate's --max-steps). For each condition of the evaluation (the
environment's reward, the recovered reward `ocr-irl`, each control) the normalised return at the
end of training (the mean over runs and over the last 10% of episodes or FQI iterations) and the
normalised mean over training; behavioural cloning (`bc`: the empirical policy of tabular
demonstrations, the expert `demos import` fitted in /demos/expert for continuous ones, rolled out
without learning on the same reset seeds) is another row with one number for both, and so is
"bc (classifier)", evaluate's own BC reference: a greedy classifier of the demonstrated
(state, action) pairs as the imitation library's BC, rolled out by evaluate on its own seeds. Over the seeds:
mean ± standard error, and the recovered reward minus each other condition as the mean ± s.e. of
the per-seed differences.

Settings of the suite (SETTINGS below): noise 0.1; demonstrations per seed as each task says
(suite_tasks.TASKS); evaluate SARSA 5 runs x 200 episodes (tabular), FQI 2 runs x 10 iterations
(continuous: evaluate's 10,000 random samples, 5 greedy episodes an iteration). Every task is
imported with the default RBF grid (3^6 centres for Acrobot's 6-d observations); `--rbf TASK=N`
sets --rbf-per-dim for a continuous task. --small shrinks
every size for a smoke run (see SMALL). Writes OUT/results.json (every number, every failure) and
OUT/report.md (the tables).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _stages import CLI, FILES  # noqa: E402
from suite_tasks import ROOT, TASKS, RandomPolicy, Task, bc_policy, record, rollout_returns  # noqa: E402

RECOVERED = "ocr-irl"
FRAME = " \t│┃╭╮╰╯─━┌┐└┘├┤┬┴┼"  # rich's table and panel borders
BC = "bc"
BC_CLASSIFIER = "bc (classifier)"


@dataclass(frozen=True)
class Settings:
    """The suite's sizes: demonstrations and the evaluation's runs, episodes and iterations."""

    noise: float = 0.1
    demo_episodes: int | None = None  # None: each task's own number
    tabular_runs: int = 5
    tabular_episodes: int = 200
    continuous_runs: int = 2
    continuous_iterations: int = 10
    samples: int | None = None  # None: evaluate's default (10,000)
    # greedy episodes per FQI iteration: 5, not evaluate's 10 (a balancing CartPole episode is 500
    # steps; with 3 runs x 20 iterations x 10 episodes one seed's evaluate took 587 s here)
    rollouts: int | None = 5


SETTINGS = Settings()
SMALL = Settings(
    demo_episodes=None,
    tabular_runs=1,
    tabular_episodes=30,
    continuous_runs=1,
    continuous_iterations=3,
    samples=1000,
    rollouts=3,
)
SMALL_DEMOS = {
    "frozenlake": 50,
    "taxi": 50,
    "cliffwalking": 30,
    "tworooms": 20,
    "keydoor": 20,
    "lavacorridor": 20,
    "mountaincar": 8,
    "acrobot": 8,
    "cartpole": 3,
    "lunarlander": 5,
}


def seeds_of(text: str) -> list[int]:
    """'0-9' -> 0..9, '3' -> [3], '1,4' -> [1, 4]."""
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out.extend(range(int(lo), int(hi or lo) + 1))
    return out


# ---------------------------------------------------------------------------------------------
# Running the command line


def last_line(text: str) -> str:
    """The last line of a child's standard error with text in it, the frame of a table or of a
    usage error's panel stripped ('' when it wrote none)."""
    lines = [line.strip(FRAME).strip() for line in text.splitlines()]
    lines = [line for line in lines if line]
    return lines[-1] if lines else ""


def run_stage(args: list[str], log: Path, *, timeout: float | None, memory_gib: float | None) -> dict:
    """Run `ocrirl args` in a child process with this checkout first on PYTHONPATH; its standard
    error goes to `log`. Returns ok, the exit code (None after a timeout), the error line and the
    wall time in seconds."""
    # the checkout first, and benchmarks/ for `--env gridworlds:NAME-v0`
    path = os.pathsep.join([str(ROOT), str(ROOT / "benchmarks"), os.environ.get("PYTHONPATH", "")])
    env = dict(os.environ, PYTHONPATH=path)

    def limit() -> None:
        if memory_gib:
            size = int(memory_gib * 2**30)
            resource.setrlimit(resource.RLIMIT_AS, (size, size))

    start = time.perf_counter()
    try:
        proc = subprocess.run(
            [*CLI, *args],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            timeout=timeout,
            preexec_fn=limit if memory_gib else None,
        )
        code, err = proc.returncode, proc.stderr
    except subprocess.TimeoutExpired as e:
        stderr = e.stderr.decode() if isinstance(e.stderr, bytes) else (e.stderr or "")
        code, err = None, stderr + f"\ntimeout: stopped after {timeout:g} s"
    log.write_text(err)
    return {
        "ok": code == 0,
        "exit_code": code,
        "error": "" if code == 0 else last_line(err),
        "seconds": time.perf_counter() - start,
    }


def stage_commands(
    task: Task, folder: Path, rec: dict, seed: int, settings: Settings, jobs: int | None, rbf: dict[str, int]
):
    """(stage, ocrirl arguments) of the default chain in `folder`, in order; `rbf` maps a task to
    the --rbf-per-dim of its import (the last one given wins over the task's own)."""
    f = {name: str(folder / file) for name, file in FILES.items()}
    demos = ["demos", "import", rec["dataset"], "--out", f["demos"], "--force", *task.import_options]
    if task.name in rbf:
        demos += ["--rbf-per-dim", str(rbf[task.name])]
    if rec["features"]:
        demos += ["--state-features", rec["features"]]
    chain = [("demos", demos)]
    previous = "demos"
    for stage in ("phase1", "phase2", "select", "extend"):
        chain.append((stage, [stage, "--in", f[previous], "--out", f[stage], "--force"]))
        previous = stage
    evaluate = ["evaluate", "--in", f["extend"], "--out", f["evaluate"], "--force", "--env", task.env_id]
    evaluate += ["--seed", str(seed)]
    if task.tabular:
        evaluate += ["--runs", str(settings.tabular_runs), "--episodes", str(settings.tabular_episodes)]
    elif task.evaluate_options:  # a learner of its own (LunarLander: DQN)
        evaluate += list(task.evaluate_options)
    else:
        evaluate += ["--runs", str(settings.continuous_runs)]
        evaluate += ["--iterations", str(settings.continuous_iterations)]
        for option, value in (("--samples", settings.samples), ("--rollouts", settings.rollouts)):
            if value is not None:
                evaluate += [option, str(value)]
    if jobs is not None:
        evaluate += ["--jobs", str(jobs)]
    chain.append(("evaluate", evaluate))
    return chain


# ---------------------------------------------------------------------------------------------
# Scores


def normalised(r, r_random: float, r_expert: float):
    """(R - R_random) / (R_expert - R_random); nan when the expert is no better than random."""
    span = r_expert - r_random
    return (np.asarray(r, float) - r_random) / span if span > 0 else np.full(np.shape(r), np.nan)


def read_evaluation(path: Path) -> tuple[list[str], np.ndarray, dict]:
    """The condition labels, /evaluate/returns (conditions, runs, episodes or iterations) and the
    EPIC distances to the task's own reward ({} where the environment has no table)."""
    with h5py.File(path, "r") as f:
        g = f["evaluate"]
        info = json.loads(g.attrs["meta"])["info"]
        return info["labels"], g["returns"][()], info.get("epic", {})


def evaluation_info(path: Path) -> dict:
    """/evaluate's info."""
    with h5py.File(path, "r") as f:
        return json.loads(f["evaluate"].attrs["meta"])["info"]


def classifier_bc(path: Path) -> float | None:
    """The mean return of `evaluate --env`'s BC reference (a greedy classifier trained on the
    demonstrations, rolled out on the environment), None in files written before it."""
    bc = evaluation_info(path).get("references", {}).get("bc", {})
    return None if bc.get("mean_return") is None else float(bc["mean_return"])


def condition_scores(returns: np.ndarray, labels: list[str], r_random: float, r_expert: float) -> dict:
    """Per condition: the raw and normalised return at the end of training (mean over runs and
    the last 10% of episodes or iterations, at least one) and the mean over training."""
    tail = max(1, returns.shape[2] // 10)
    final = returns[:, :, -tail:].mean(axis=(1, 2))
    mean = returns.mean(axis=(1, 2))
    nf, nm = normalised(final, r_random, r_expert), normalised(mean, r_random, r_expert)
    return {
        lab: {
            "final": float(nf[i]),
            "mean": float(nm[i]),
            "final_raw": float(final[i]),
            "mean_raw": float(mean[i]),
        }
        for i, lab in enumerate(labels)
    }


def run_one(task: Task, seed: int, out: Path, settings: Settings, options: argparse.Namespace) -> dict:
    """Record, run the chain, score one (task, seed); every failure recorded, never raised."""
    folder = out / task.name / f"seed-{seed}"
    folder.mkdir(parents=True, exist_ok=True)
    result: dict = {"task": task.name, "env": task.env_id, "seed": seed, "stages": {}, "failed": None}
    episodes = settings.demo_episodes or (SMALL_DEMOS[task.name] if options.small else task.episodes)
    try:
        rec = record(task, seed, folder, episodes=episodes, noise=settings.noise)
    except Exception as e:  # the recorder is part of the benchmark: its failure is a result too
        result["failed"] = "record"
        result["stages"]["record"] = {"ok": False, "exit_code": None, "error": f"{type(e).__name__}: {e}"}
        return result
    rng = np.random.default_rng([seed, 1])
    n_actions = int(task.make().action_space.n)
    random_returns = rollout_returns(task, RandomPolicy(n_actions), rec["reset_seeds"], rng)
    r_expert, r_random = float(np.mean(rec["returns"])), float(random_returns.mean())
    result["demos"] = {
        "episodes": episodes,
        "expert_return": r_expert,
        "random_return": r_random,
        "expert_returns": rec["returns"],
        "random_returns": random_returns.tolist(),
    }
    print(
        f"{task.name} seed {seed}: {episodes} episodes, expert {r_expert:.3f}, random {r_random:.3f}",
        flush=True,
    )
    scores: dict = {}
    for stage, args in stage_commands(task, folder, rec, seed, settings, options.jobs, options.rbf):
        status = run_stage(
            args, folder / f"{stage}.log", timeout=options.timeout, memory_gib=options.memory_gib
        )
        result["stages"][stage] = status | {"command": ["ocrirl", *args]}
        print(
            f"  {stage}: {'ok' if status['ok'] else 'FAILED ' + repr(status['error'])} "
            f"({status['seconds']:.1f} s)",
            flush=True,
        )
        if not status["ok"]:
            result["failed"] = stage
            break
        if stage == "demos":
            with h5py.File(folder / FILES["demos"], "r") as f:
                result["demos"]["steps"] = json.loads(f["demos"].attrs["meta"])["info"]["n_steps"]
            try:
                bc = rollout_returns(task, bc_policy(folder / FILES["demos"]), rec["reset_seeds"], rng)
            except Exception as e:  # behavioural cloning is this suite's code: recorded, the chain goes on
                result["bc_error"] = f"{type(e).__name__}: {e}"
                continue
            r_bc = float(normalised(bc.mean(), r_random, r_expert))
            scores[BC] = {
                "final": r_bc,
                "mean": r_bc,
                "final_raw": float(bc.mean()),
                "mean_raw": float(bc.mean()),
            }
    if result["failed"] is None:
        labels, returns, epic = read_evaluation(folder / FILES["evaluate"])
        scores = condition_scores(returns, labels, r_random, r_expert) | scores
        result["traps"] = evaluation_info(folder / FILES["evaluate"]).get("traps", {})
        bc = classifier_bc(folder / FILES["evaluate"])
        if bc is not None:  # evaluate's greedy classifier (the imitation library's BC), normalised here
            value = float(normalised(bc, r_random, r_expert))
            scores[BC_CLASSIFIER] = {"final": value, "mean": value, "final_raw": bc, "mean_raw": bc}
        result["evaluation_shape"] = list(returns.shape)
        result["epic"] = epic
    result["conditions"] = scores
    return result


# ---------------------------------------------------------------------------------------------
# Summaries over seeds


def mean_se(values: list[float]) -> tuple[float, float, int]:
    """Mean, standard error (nan below two values) and count of the finite values."""
    x = np.asarray([v for v in values if np.isfinite(v)], float)
    if len(x) == 0:
        return float("nan"), float("nan"), 0
    se = float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")
    return float(x.mean()), se, len(x)


def summarise(results: list[dict]) -> dict:
    """Per task: each condition's normalised final return and mean over training over the seeds
    (mean, s.e., n), the recovered reward minus each other condition (per-seed differences), the
    failures."""
    summary: dict = {}
    for name in dict.fromkeys(r["task"] for r in results):
        rows = [r for r in results if r["task"] == name]
        labels = list(dict.fromkeys(lab for r in rows for lab in r.get("conditions", {})))
        conditions = {
            lab: {
                k: mean_se([r["conditions"][lab][k] for r in rows if lab in r.get("conditions", {})])
                for k in ("final", "mean")
            }
            for lab in labels
        }
        contrasts = {}
        for lab in labels:
            if lab == RECOVERED:
                continue
            both = [r["conditions"] for r in rows if {RECOVERED, lab} <= set(r.get("conditions", {}))]
            contrasts[lab] = {
                k: mean_se([c[RECOVERED][k] - c[lab][k] for c in both]) for k in ("final", "mean")
            }
        failures = [
            {
                "seed": r["seed"],
                "stage": r["failed"],
                **{k: r["stages"][r["failed"]][k] for k in ("exit_code", "error")},
            }
            for r in rows
            if r["failed"]
        ]
        epic = {
            coverage: {
                lab: mean_se([r["epic"][coverage][lab] for r in rows if r.get("epic", {}).get(coverage)])
                for lab in dict.fromkeys(lab for r in rows for lab in r.get("epic", {}).get(coverage, {}))
            }
            for coverage in dict.fromkeys(c for r in rows for c in r.get("epic", {}))
        }
        summary[name] = {
            "env": rows[0]["env"],
            "traps": trap_summary(rows),
            "epic": epic,
            "seeds": [r["seed"] for r in rows],
            "expert_return": mean_se([r["demos"]["expert_return"] for r in rows if "demos" in r]),
            "random_return": mean_se([r["demos"]["random_return"] for r in rows if "demos" in r]),
            "conditions": conditions,
            "recovered_minus": contrasts,
            "failures": failures,
        }
    return summary


def trap_summary(rows: list[dict]) -> dict:
    """Per reward, over the seeds' no-trap checks (evaluate's `traps`): the most trapped states
    on one seed and in all, the most trapped start states, the states reaching the goal."""
    out = {}
    for lab in dict.fromkeys(lab for r in rows for lab in r.get("traps", {})):
        checks = [r["traps"][lab] for r in rows if lab in r.get("traps", {})]
        out[lab] = {
            "seeds": len(checks),
            "trapped_max": max(c["trapped"] for c in checks),
            "trapped_total": sum(c["trapped"] for c in checks),
            "trapped_starts_max": max(c["trapped_starts"] for c in checks),
            "reached": max(c["reached"] for c in checks),
        }
    return out


def trap_table(traps: dict) -> list[str]:
    """The report's lines of the no-trap check ([] without one)."""
    if not traps:
        return []
    out = [
        "",
        "No-trap check (value iteration on the table): the states from which the task's own optimal "
        "policy reaches the goal and the reward's does not, the most on one seed (in all seeds), and "
        "the start states among them:",
        "",
        "| reward | trapped states | trapped start states | states reaching the goal |",
        "| --- | --- | --- | --- |",
    ]
    for lab, t in traps.items():
        trapped = f"{t['trapped_max']} ({t['trapped_total']})"
        out.append(f"| {lab} | {trapped} | {t['trapped_starts_max']} | {t['reached']} |")
    return out


def fmt(stat: tuple[float, float, int]) -> str:
    """'m ± se' ('m' alone with one value, '—' with none)."""
    m, se, n = stat
    if n == 0:
        return "—"
    return f"{m:+.3f}" if n == 1 else f"{m:+.3f} ± {se:.3f}"


def markdown(summary: dict, settings: Settings, seeds: list[int]) -> str:
    """The report: per task the conditions, the contrasts and the failures."""
    out = [
        f"# ocrirl on gymnasium tasks, seeds {seeds[0]}–{seeds[-1]} ({len(seeds)})",
        "",
        "Normalised return (R − R_random) / (R_expert − R_random) per seed, mean ± s.e. over seeds. "
        "final: the last 10% of episodes (SARSA) or FQI iterations; mean: over all of training. "
        f"Settings: {json.dumps(settings.__dict__)}.",
        "",
    ]
    for name, s in summary.items():
        out += [
            f"## {name} ({s['env']})",
            "",
            f"R_expert {fmt(s['expert_return'])}, R_random {fmt(s['random_return'])} (raw returns).",
            "",
            "| condition | final | mean over training | seeds |",
            "| --- | --- | --- | --- |",
        ]
        for lab, c in s["conditions"].items():
            out.append(f"| {lab} | {fmt(c['final'])} | {fmt(c['mean'])} | {c['final'][2]} |")
        if any(c["final"][2] for c in s["recovered_minus"].values()):
            out += [
                "",
                f"| {RECOVERED} minus | final | mean over training | seeds |",
                "| --- | --- | --- | --- |",
            ]
            for lab, c in s["recovered_minus"].items():
                if c["final"][2]:
                    out.append(f"| {lab} | {fmt(c['final'])} | {fmt(c['mean'])} | {c['final'][2]} |")
        if s.get("epic"):
            coverages = list(s["epic"])
            out += [
                "",
                "EPIC distance to the task's own reward (0: equal up to shaping and scale, 1: opposite):",
                "",
                "| reward | " + " | ".join(coverages) + " |",
                "| --- |" + " --- |" * len(coverages),
            ]
            for lab in s["epic"][coverages[0]]:
                out.append(
                    f"| {lab} | "
                    + " | ".join(fmt(s["epic"][c].get(lab, (0, 0, 0))) for c in coverages)
                    + " |"
                )
        out += trap_table(s.get("traps", {}))
        if s["failures"]:
            out += ["", "Failures:", ""]
            out += [
                f"- seed {f['seed']}, {f['stage']} (exit {f['exit_code']}): `{f['error']}`"
                for f in s["failures"]
            ]
        out.append("")
    return "\n".join(out)


def finite(x):
    """`x` with every nan or infinity replaced by None (strict JSON)."""
    if isinstance(x, dict):
        return {k: finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [finite(v) for v in x]
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def write_report(out: Path, settings: dict, seeds: list[int], results: list[dict]) -> None:
    """OUT/results.json (every number, strict JSON) and OUT/report.md of `results`."""
    summary = summarise(results)
    blob = {"settings": settings, "seeds": seeds, "results": results, "summary": summary}
    (out / "results.json").write_text(json.dumps(finite(blob), indent=1, allow_nan=False))
    (out / "report.md").write_text(markdown(summary, Settings(**settings), seeds))


def merged_results(folders: list[str], key: str, order: list[str]) -> tuple[dict, list[dict]]:
    """The settings and results of several runs' results.json, the first result of each
    (r[key], seed) kept, sorted by `order` of r[key] and then seed; refused (SystemExit) when the
    runs were made with other settings."""
    runs = [json.loads((Path(f) / "results.json").read_text()) for f in folders]
    if any(r["settings"] != runs[0]["settings"] for r in runs):
        raise SystemExit("the runs were made with other settings: merge only runs of one protocol")
    seen, results = set(), []
    for r in (r for run in runs for r in run["results"]):
        if (r[key], r["seed"]) not in seen:
            seen.add((r[key], r["seed"]))
            results.append(r)
    results.sort(key=lambda r: (order.index(r[key]), r["seed"]))
    return runs[0]["settings"], results


def merge(folders: list[str], out: Path) -> None:
    """One report of several runs' results.json, in task order, the first (task, seed) kept."""
    settings, results = merged_results(folders, "task", list(TASKS))
    out.mkdir(parents=True, exist_ok=True)
    write_report(out, settings, sorted({r["seed"] for r in results}), results)
    print(f"{out / 'results.json'}, {out / 'report.md'}")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", default="10-19", help="0-9 for choosing defaults, 10-19 for the report")
    parser.add_argument("--tasks", default=",".join(TASKS), help=f"comma-separated, of {', '.join(TASKS)}")
    parser.add_argument("--out", default="suite", help="folder of every artifact, results.json and report.md")
    parser.add_argument("--small", action="store_true", help="smoke-run sizes (SMALL) instead of SETTINGS")
    parser.add_argument("--jobs", type=int, help="evaluate --jobs (default: evaluate's own)")
    parser.add_argument("--timeout", type=float, help="seconds before a stage is stopped (a failure)")
    parser.add_argument("--memory-gib", type=float, help="address-space limit of each stage's process")
    parser.add_argument(
        "--rbf",
        action="append",
        default=[],
        metavar="TASK=N",
        help="demos import --rbf-per-dim N for a continuous task (repeatable), e.g. cartpole=3",
    )
    parser.add_argument(
        "--merge",
        nargs="+",
        metavar="FOLDER",
        help="write OUT's results.json and report.md from these runs' results.json instead of running "
        "(the first run of a task and seed wins): a suite split over several processes",
    )
    args = parser.parse_args()
    if args.merge:
        merge(args.merge, Path(args.out))
        return
    try:
        args.rbf = {name: int(n) for name, n in (item.split("=") for item in args.rbf)}
    except ValueError:
        parser.error("--rbf takes TASK=N, e.g. cartpole=3")
    unknown = [t for t in args.tasks.split(",") if t not in TASKS]
    if unknown:
        parser.error(f"unknown task(s) {', '.join(unknown)}: choose from {', '.join(TASKS)}")
    settings = SMALL if args.small else SETTINGS
    seeds, out = seeds_of(args.seeds), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for name in args.tasks.split(","):
        for seed in seeds:
            results.append(run_one(TASKS[name], seed, out, settings, args))
            write_report(out, settings.__dict__, seeds, results)
    print(f"{out / 'results.json'}, {out / 'report.md'}")


if __name__ == "__main__":
    main()
