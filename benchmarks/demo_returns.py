"""How each reward of an artifact scores the expert's own demonstrations, by how they ended.

    python3 benchmarks/demo_returns.py suite-report/lunarlander/seed-1*/model.h5

For every demonstrated episode, its discounted return (the demonstrations' gamma) under each
reward the artifact holds (the recovered one and its controls), a step into the absorbing state
that ends an absorbed episode paying gamma times the reward's terminal value, exactly what a
learner trained on the reward is paid (`transition_reward`). The episodes are grouped by how they
ended, read off the data's own rewards: "best" where an absorbed episode's last reward is the
largest last reward of the absorbed episodes (LunarLander: a landing's +100), "other" for the
other absorbed ones (a crash's -100), "truncated" for the rest. A reward under which the expert's
"other" endings score above its "best" ones makes failing quickly optimal whatever the learner:
the diagnosis of a reward, not of an evaluation. Also each reward's Spearman correlation, over
the episodes, between the recovered return and the task's own discounted return.

Needs demonstrations with rewards (`demos import` of data that record them). No training: a few
seconds per artifact.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from schemas.artifact import load_reward_models, read_artifact  # noqa: E402
from stages.learners.rollouts import demos_from  # noqa: E402


def discounted(rewards: np.ndarray, gamma: float) -> float:
    """sum_t gamma^t r_t of one episode's rewards (T,)."""
    return float(np.sum(rewards * gamma ** np.arange(len(rewards))))


def episode_returns(model, demos, gamma: float) -> np.ndarray:
    """(N,) each demonstrated episode's discounted return under `model`, the absorbing step's
    terminal value included (`transition_reward` where the model has one)."""
    out = np.zeros(demos.n_trajectories)
    for i in range(demos.n_trajectories):
        lo, hi = demos.offsets[i], demos.offsets[i + 1]
        s, a = demos.state[lo:hi], demos.action[lo:hi]
        nxt = np.concatenate([s[1:], demos.final_state[i : i + 1]])
        done = np.zeros(hi - lo, dtype=bool)
        done[-1] = bool(demos.absorbed[i])
        if hasattr(model, "transition_reward"):
            r = model.transition_reward(s, a.astype(float) if s.ndim > 1 else a, nxt, done, gamma=gamma)
        else:
            r = model(s, a)
        out[i] = discounted(np.asarray(r, float), gamma)
    return out


def ending_kinds(demos) -> np.ndarray:
    """(N,) "best", "other" or "truncated": how each episode ended, by its last reward."""
    last = np.array([demos.reward[demos.offsets[i + 1] - 1] for i in range(demos.n_trajectories)])
    absorbed = np.asarray(demos.absorbed, bool)
    kinds = np.full(demos.n_trajectories, "truncated", dtype=object)
    if absorbed.any():
        top = last[absorbed].max()
        kinds[absorbed] = np.where(np.isclose(last[absorbed], top), "best", "other")
    return kinds


def score(path: Path) -> dict:
    """Per reward label: the mean discounted return of each kind of ending and the Spearman
    correlation with the task's own returns; the counts of each kind."""
    art = read_artifact(path, needs=("demos", "extend"), stage="demo_returns")
    demos = demos_from(art["demos"].arrays)
    gamma = float(art["demos"].info["domain"]["gamma"])
    kinds = ending_kinds(demos)
    own = np.array(
        [
            discounted(demos.reward[demos.offsets[i] : demos.offsets[i + 1]], gamma)
            for i in range(demos.n_trajectories)
        ]
    )
    out: dict = {"counts": {k: int(np.sum(kinds == k)) for k in ("best", "other", "truncated")}}
    for label, model in load_reward_models(path).items():
        ret = episode_returns(model, demos, gamma)
        row = {k: float(ret[kinds == k].mean()) for k in ("best", "other", "truncated") if np.any(kinds == k)}
        row["spearman_with_task"] = float(spearmanr(ret, own)[0]) if np.ptp(own) > 0 else None
        out[label] = row
    out["task"] = {
        k: float(own[kinds == k].mean()) for k in ("best", "other", "truncated") if np.any(kinds == k)
    }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "artifacts", nargs="+", help="extend outputs (model.h5) with demonstrations that have rewards"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object per artifact")
    args = parser.parse_args()
    for path in args.artifacts:
        result = score(Path(path))
        if args.json:
            print(json.dumps({"artifact": path} | result))
            continue
        c = result["counts"]
        print(f"{path}: {c['best']} best endings, {c['other']} other, {c['truncated']} truncated")
        for label, row in result.items():
            if label == "counts":
                continue
            cells = "  ".join(f"{k} {row[k]:9.2f}" for k in ("best", "other", "truncated") if k in row)
            rho = row.get("spearman_with_task")
            print(f"  {label:16s} {cells}" + (f"  spearman {rho:+.2f}" if rho is not None else ""))


if __name__ == "__main__":
    main()
