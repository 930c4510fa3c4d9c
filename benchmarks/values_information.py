"""What the recovered values know about the task, against the optimal advantage A* of its own
reward (issue 27; docs/choices.md, "What the values know"), from a suite run's artifacts:

    python3 benchmarks/suite.py --seeds 10-19 --out suite-report      # or any suite folder
    python3 benchmarks/values_information.py suite-report --out values.md

For every tabular task and seed of the folder (TASK/seed-K/reward.h5: the demonstrations, Phase 1
and select), the points (option, state, action) get five scores: the recovered value R
(/select/reward), its negation, the demonstrated count of the point, its share of its (option,
state)'s demonstrated steps, and the fitted expert's log-probability log pi-hat(a|s); and the
task's A*(s, a) by value iteration on the environment's own table (`stages.common.tables`). Per
score (`stages.common.values.values_information`, 200 state-clustered bootstrap resamples): the
AUC separating the demonstrated optimal actions (A* = 0) from the noisy expert's others, the
within-state order of the actions demonstrated at one state, and for R whether it adds to count,
share and log pi-hat in a logistic model (likelihood-ratio p). The report gives, per task, the
mean over seeds and how many seeds are better than chance (p < 0.05); OUT.json every number.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from suite_tasks import ROOT, TASKS  # noqa: E402

sys.path.insert(0, str(ROOT))

from schemas.artifact import read_artifact  # noqa: E402
from stages.common.tables import optimal_advantage  # noqa: E402
from stages.common.values import values_information  # noqa: E402
from stages.domains.imported.tabular_env import VALUE_BASE, point_scores  # noqa: E402

SCORES = ("R", "-R", "count", "share", "log pi-hat")


def task_advantage(task_name: str, gamma: float) -> np.ndarray:
    """(S, A) A* of the task's own reward on its environment's table."""
    env = TASKS[task_name].make()
    u = env.unwrapped
    adv = optimal_advantage(u.P, env.observation_space.n, env.action_space.n, gamma)
    env.close()
    return adv


def analyse(folder: Path, n_boot: int) -> list[dict]:
    """One row per (task, seed) of the suite folder with a select artifact."""
    rows = []
    for name, task in TASKS.items():
        if not task.tabular:
            continue
        for run in sorted((folder / name).glob("seed-*"), key=lambda p: int(p.name.split("-")[1])):
            path = run / "reward.h5"
            if not path.exists():
                continue
            art = read_artifact(path)
            scores, s, a = point_scores(art)
            adv = task_advantage(name, art["demos"].info["domain"]["gamma"])[s, a]
            out = values_information(scores, adv, s, n_boot=n_boot, seed=0, added_to=VALUE_BASE)
            rows.append({"task": name, "seed": int(run.name.split("-")[1])} | out)
            print(f"{name} {run.name}: {out['points']} points, {out['optimal']} optimal", flush=True)
    return rows


def fmt_mean(values: list[float | None]) -> str:
    x = np.array([v for v in values if v is not None], float)
    if len(x) == 0:
        return "—"
    se = x.std(ddof=1) / np.sqrt(len(x)) if len(x) > 1 else float("nan")
    return f"{x.mean():.2f} ± {se:.2f}" if len(x) > 1 else f"{x.mean():.2f}"


def markdown(rows: list[dict]) -> str:
    out = [
        "# What the recovered values know, against the task's optimal advantage",
        "",
        "Per task: the mean ± s.e. over seeds of the AUC separating the demonstrated optimal "
        "actions (A* = 0) from the noisy expert's others, and of the within-state order; in "
        "brackets the seeds whose estimate differs from chance (state-clustered bootstrap p < "
        "0.05; an AUC below 0.5 is worse than chance), of the seeds where it is defined. Last "
        "column: does R add to count, share and log pi-hat in a logistic model (the seeds with "
        "likelihood-ratio p < 0.05, and the range of p).",
        "",
        "| task | points (optimal) | score | AUC | within-state order | R adds to the others |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name in dict.fromkeys(r["task"] for r in rows):
        mine = [r for r in rows if r["task"] == name]
        pts = f"{np.mean([r['points'] for r in mine]):.0f} ({np.mean([r['optimal'] for r in mine]):.0f})"
        for score in SCORES:
            cells = []
            for key in ("auc", "within_state"):
                stats = [r["scores"][score][key] for r in mine]
                sig = sum(1 for st in stats if st["p"] is not None and st["p"] < 0.05)
                n = sum(1 for st in stats if st["p"] is not None)
                cells.append(f"{fmt_mean([st['value'] for st in stats])} [{sig}/{n}]")
            adds = ""
            if score == "R":
                ps = [r["scores"]["R"]["adds_to"]["p"] for r in mine if "adds_to" in r["scores"]["R"]]
                if ps:
                    adds = f"{sum(p < 0.05 for p in ps)}/{len(ps)} (p {min(ps):.2g}–{max(ps):.2g})"
            out.append(f"| {name} | {pts} | {score} | {cells[0]} | {cells[1]} | {adds} |")
            name, pts = "", ""
    return "\n".join(out) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("folder", help="a benchmarks/suite.py output folder")
    parser.add_argument("--out", default="values.md", help="the report (markdown); OUT.json beside it")
    parser.add_argument("--boot", type=int, default=200, help="bootstrap resamples per statistic")
    args = parser.parse_args()
    rows = analyse(Path(args.folder), args.boot)
    out = Path(args.out)
    out.write_text(markdown(rows))
    out.with_suffix(".json").write_text(json.dumps(rows, indent=1))
    print(f"{out}, {out.with_suffix('.json')}")


if __name__ == "__main__":
    main()
