"""The support-aware extensions of imported rewards (docs/choices.md, "Held-out tasks").

Five extensions of the method, each applied alike to the recovered reward and to its controls so
that the report can say what the method's own values add (SPEC section 6):

- **The share test** (`share_support`): a noisy expert's random actions are not its support. A
  demonstrated pair (w, s, a) stays on the support only where a's share of the demonstrated steps
  of option w at s is at least `share` (default 1/|A|, as often as a uniformly random policy
  would take it) — the tabular form of car on the hill's k-NN share test.
- **The expert's fit at undemonstrated states** (`expert_rows`): at a state no demonstration
  visited, the reward row is the fitted expert's log-probability log pi-hat(a|s) placed below the
  support's band, the same for the recovered reward and every control: the policy class (linear
  in the state features) generalises where the support says nothing. Copying the rows of the
  nearest demonstrated states (0.2.0) put turning in place on the support and moving off it at
  held-out states of a door-key gridworld, whose learner then turned for ever. Without state
  features the fit is uniform there and the rows are the fill.
- **Termination as the expert shows it** (`expert_termination`, `termination_scaled`): whether
  most demonstrations end at absorbing states (the expert seeks termination: a goal) or most are
  truncated (it avoids termination: balancing) is read off the data, and the reward is placed
  relative to the absorbing state's value 0 accordingly: every step below 0 for a seeker (so no
  loop on the support is as good as the goal), the support above 0 and the rest below for an
  avoider (so ending the episode is never a way out); the support in a narrow band next to 0,
  far above the rest. A reward of one sign on every step is otherwise biased about termination
  whatever the task ("reward bias", Kostrikov et al. 2019).
- **The value of an ending no demonstration showed** (`demonstrated_ends`, `terminal_values`):
  a learner's step into an absorbing state that no demonstration ended in (a seeker's
  demonstrations only: an avoider's falls are not its goal) is worth
  `-UNDEMONSTRATED_END * m / (1 - gamma)` more than one into a demonstrated ending — nine
  tenths of staying for ever at the support band's cheapest step. Without it every absorbing state is
  worth 0 to a seeker's table, and beside LavaCorridor's lava one step into it ends the costs
  sooner than the way round to the goal. The penalty is less than any loop costs for ever (at
  least m a step), so ending anywhere still beats never ending: it cannot trap a state from
  which only an undemonstrated ending is left (a goal reached without the key the expert always
  carried), where a penalty of a whole off-support eternity (a kernel model's) would.

Continuous point values (a kernel model's, whose off-support fill lies one range below them) are
placed against the absorbing value the same way by `placed_point_values`.

And a third control that generalises by construction: the fitted expert's own log-probability
`log sum_w pi_Omega(w|s) pi_w(a|s)` (`expert_log_probability`), a reward under which an
entropy-regularised optimal expert is optimal up to shaping. If the recovered reward does not
beat it, the method adds nothing over behavioural cloning's likelihood.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import log_softmax, softmax

# The support's band next to the absorbing value 0, on a unit range: the support's values go to
# [-2 m, -m] (an expert that ends episodes) or [m, 2 m] (one that never does), the rest to
# [-1, -3 m]. Chosen on the suite's seeds 0-9 (benchmarks/suite.py; docs/choices.md): with the
# whole table spread over [-1, -0.1] SARSA's final goal rate on FrozenLake was 0.02 and its final
# return on Taxi -286; with m = 0.003, 0.01, 0.02 they were 0.71-0.74 and -12 to -21 (Taxi's own
# reward: -50).
STEP_MARGIN = 0.01
# The cost of ending in an absorbing state no demonstration ended in, as a share of the value of
# staying on the support for ever at its band's cheapest step, m / (1 - gamma). Below 1, so that
# ending anywhere beats every loop (at 1, ending after a cheapest step ties with looping on such
# steps for ever). The suite's choice seeds cannot tell 0.5 to 0.99 apart (the no-trap check's
# LavaCorridor traps, seeds 0-9: 56 at 0, 12 at 0.3, 1 from 0.5 to 0.99; seeds 20-29: 45, 8, 2;
# the ones left are lava cells the noisy expert itself ended in, a demonstrated ending); report
# seed 15 showed 0.5 too weak (a detour whose first, off-support turn costs 0.7 lost to the
# lava: 6 cells), hence the largest value that keeps a tenth of the bound's margin, reported on
# the fresh seeds 30-39 (docs/choices.md).
UNDEMONSTRATED_END = 0.9


def demonstrated_counts(
    option: np.ndarray,
    state: np.ndarray,
    action: np.ndarray,
    *,
    n_options: int,
    n_states: int,
    n_actions: int,
) -> np.ndarray:
    """(K, S, A) the number of demonstrated steps of each (option, state, action): option, state,
    action (T,) int."""
    flat = np.ravel_multi_index((option, state, action), (n_options, n_states, n_actions))
    return np.bincount(flat, minlength=n_options * n_states * n_actions).reshape(
        n_options, n_states, n_actions
    )


def share_support(counts: np.ndarray, share: float) -> np.ndarray:
    """(K, S, A) bool: a pair's demonstrated share `counts[w, s, a] / sum_a' counts[w, s, a']` is
    at least `share` (and positive). counts (K, S, A) int."""
    total = counts.sum(axis=2, keepdims=True)
    frac = np.divide(counts, total, out=np.zeros(counts.shape), where=total > 0)
    return (counts > 0) & (frac >= share - 1e-12)


def expert_rows(log_pi: np.ndarray, demonstrated: np.ndarray) -> np.ndarray:
    """(S, A) the learner's reward at the states no demonstration visited (nan at the others): the
    fitted expert's log-probability log pi-hat(a|s) there (its policy class linear in the state
    features generalises from the demonstrated states), affinely onto [-1, -3 m] over those
    states' pairs, the range below the support's band (m = STEP_MARGIN): the action the expert
    would take costs about as little as a step on the support, the others up to a step off it.
    log_pi (S, A), demonstrated (S,) bool. A constant log pi-hat (a tabular fit knows nothing there)
    gives -1 everywhere, the fill."""
    out = np.full(log_pi.shape, np.nan)
    todo = ~demonstrated
    if todo.any():
        out[todo] = _onto(log_pi[todo], -1.0, -3.0 * STEP_MARGIN)
    return out


def nearest_distance(features: np.ndarray, demonstrated: np.ndarray) -> np.ndarray:
    """(S,) the distance of each state's features (S, f) to the nearest demonstrated state's
    (0 at those; inf when none is demonstrated): how far the expert's fit reaches."""
    if not demonstrated.any():
        return np.full(len(features), np.inf)
    return cKDTree(features[demonstrated]).query(features)[0]


SEEKS_SHARE = 0.5  # the share of absorbed demonstrations from which an expert seeks termination


def expert_termination(absorbed: np.ndarray) -> str:
    """ "seeks" when at least SEEKS_SHARE (half) of the demonstrations (absorbed (N,) bool) ended
    in an absorbing state, else "avoids": the majority decides, so one fall among the balancing
    demonstrations of an avoider, or one time-out among a seeker's, does not turn the relation
    (and with it the sign of every step)."""
    frac = float(np.mean(absorbed)) if len(absorbed) else 0.0
    return "seeks" if frac >= SEEKS_SHARE else "avoids"


def termination_info(absorbed: np.ndarray) -> dict:
    """What `/extend`'s info says of termination: the relation read off absorbed (N,) bool
    (`expert_termination`), how many of the N demonstrations were absorbed, and the margin."""
    return {
        "relation": expert_termination(absorbed),
        "absorbed": int(np.sum(absorbed)),
        "episodes": len(absorbed),
        "step_margin": STEP_MARGIN,
    }


def demonstrated_ends(
    final_state: np.ndarray, absorbed: np.ndarray, relation: str, n_states: int
) -> np.ndarray:
    """(S,) bool: the absorbing states the demonstrations ended in (final_state (N,) indices,
    absorbed (N,) bool), for an expert that seeks termination; none for one that avoids it
    (its few falls are not its goal: every absorbing arrival is off its support)."""
    ends = np.zeros(n_states, dtype=bool)
    if relation != "avoids":
        ends[np.asarray(final_state, np.int64)[np.asarray(absorbed, bool)]] = True
    return ends


def terminal_values(ends: np.ndarray, gamma: float) -> np.ndarray:
    """(S,) the value of arriving in each state when the episode ends there, for a learner with
    discount gamma: 0 at a demonstrated ending (ends (S,) bool, `demonstrated_ends`),
    -UNDEMONSTRATED_END * m / (1 - gamma) elsewhere (m = STEP_MARGIN)."""
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1), got {gamma}")
    return np.where(np.asarray(ends, bool), 0.0, -UNDEMONSTRATED_END * STEP_MARGIN / (1.0 - gamma))


def _onto(values: np.ndarray, lo: float, hi: float, constant: float | None = None) -> np.ndarray:
    """Affine map of values onto [lo, hi]; a constant maps to `constant` (default lo)."""
    vmin, vmax = float(values.min()), float(values.max())
    if vmax - vmin <= 1e-12 * max(1.0, abs(vmin), abs(vmax)):
        return np.full_like(values, lo if constant is None else constant)
    return lo + (hi - lo) * (values - vmin) / (vmax - vmin)


def termination_scaled(table: np.ndarray, on_support: np.ndarray, relation: str) -> np.ndarray:
    """The reward the learner trains on, placed against the absorbing value 0.

    table (S, A), on_support (S, A) bool; m = STEP_MARGIN. The support's values go affinely to a
    narrow band next to 0 — [-2 m, -m] for "seeks"/"mixed" (every step costs a little, so ending
    at the goal beats any loop), [m, 2 m] for "avoids" (staying on the support beats ending) —
    and the rest to [-1, -3 m], far below: leaving the support costs far more than any choice
    within it, where the recovered values order the actions. Order within each part is kept.
    Constant support values (the support indicator) go to the band's edge next to 0, -m or m, as
    `placed_point_values` puts a kernel model's; a constant rest goes to -1.
    """
    m = STEP_MARGIN
    if relation in ("seeks", "mixed"):  # "mixed": files of 0.2.0, whose rule had a third answer
        band, edge = (-2.0 * m, -m), -m
    elif relation == "avoids":
        band, edge = (m, 2.0 * m), m
    else:
        raise ValueError(f"unknown relation to termination '{relation}': seeks or avoids")
    out = np.empty_like(table)
    if on_support.any():
        out[on_support] = _onto(table[on_support], *band, constant=edge)
    if (~on_support).any():
        out[~on_support] = _onto(table[~on_support], -1.0, -3.0 * m)
    return out


def expert_policy(
    theta: np.ndarray, q_omega: np.ndarray, *, temperature: float, temperature_omega: float
) -> np.ndarray:
    """(S, A) the fitted expert's action distribution `sum_w pi_Omega(w|s) pi_w(a|s)` from its
    logits theta (K, S, A) and q_omega (S, K) (Boltzmann at the given temperatures)."""
    pi = softmax(theta / temperature, axis=2)
    pi_omega = softmax(q_omega / temperature_omega, axis=1)
    return np.einsum("sw,wsa->sa", pi_omega, pi)


def expert_log_probability(
    theta: np.ndarray, q_omega: np.ndarray, *, temperature: float, temperature_omega: float
) -> np.ndarray:
    """(S, A) `log sum_w pi_Omega(w|s) pi_w(a|s)`, computed in log space (no underflow)."""
    log_pi = log_softmax(theta / temperature, axis=2)
    log_omega = log_softmax(q_omega / temperature_omega, axis=1)
    z = log_omega.T[:, :, None] + log_pi  # (K, S, A)
    top = z.max(axis=0)
    return top + np.log(np.exp(z - top).sum(axis=0))


def placed_point_values(values: np.ndarray, relation: str) -> np.ndarray:
    """Point values (n,) of a kernel reward model placed against the absorbing value 0, so that
    the model's fill `min - (max - min)` (`stages.method.extend.fill_below`) lands at -1 for a seeker
    and below 0 for an avoider: "seeks"/"mixed" onto [-(1 + m) / 2, -m], "avoids" onto [m, 1]
    (the fill then at 2 m - 1), m = STEP_MARGIN; constant values go to -m or m (the fill one
    below). A positive affine map: the order of the values, and so every ranking, is kept."""
    if relation in ("seeks", "mixed"):
        lo, hi = -(1.0 + STEP_MARGIN) / 2.0, -STEP_MARGIN
    elif relation == "avoids":
        lo, hi = STEP_MARGIN, 1.0
    else:
        raise ValueError(f"unknown relation to termination '{relation}': seeks or avoids")
    return _onto(values, lo, hi, constant=hi if relation != "avoids" else lo)


def state_only(table: np.ndarray) -> np.ndarray:
    """(S, A) the state-only form of a learner's reward table (S, A): r(s) = max_a R(s, a) for every
    action at s, a reward of being in a state, not of the action taken there (the form AIRL, Fu,
    Luo & Levine 2018, argues is disentangled from the dynamics and transfers across them). With
    the support-aware placement, a demonstrated state is worth its best supported step and an
    undemonstrated one the fitted expert's best action's value."""
    return np.repeat(table.max(axis=1, keepdims=True), table.shape[1], axis=1)
