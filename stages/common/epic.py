"""The EPIC distance between tabular rewards (Gleave, Dennis, Legg, Russell & Leike, "Quantifying
Differences in Reward Functions", ICLR 2021, section 4): a measure of reward quality that needs no
learner.

Shapes: S states, A actions. A reward is (S, A) — R(s, a), independent of the next state — or
(S, A, S) — R(s, a, s'). Distributions are arrays of non-negative weights summing to 1: D_S (S,)
and D_A (A,) of the canonicalisation, the coverage D (S, A, S) over transitions (s, a, s').

- Canonically shaped reward (Definition 4.1), with S, S' ~ D_S and A ~ D_A independent:

      C(R)(s, a, s') = R(s, a, s') + E[gamma R(s', A, S') - R(s, A, S') - gamma R(S, A, S')]
                     = R(s, a, s') + gamma m(s') - m(s) - gamma E_S[m(S)],
      m(x) = E_{A, S'}[R(x, A, S')].

  C(R + gamma Phi(s') - Phi(s)) = C(R) for every potential Phi (S,) and every D_S, D_A, and
  C(R + c) = C(R): the potential and the constant cancel term by term.
- Pearson distance D_rho(X, Y) = sqrt(1 - rho(X, Y)) / sqrt(2), rho the Pearson correlation.
- EPIC(R_A, R_B) = D_rho(C(R_A)(S, A, S'), C(R_B)(S, A, S')), (S, A, S') ~ D. A pseudometric with
  values in [0, 1]: 0 for rewards equal up to potential shaping and positive scaling, 1 for a
  reward and its negation.

D_rho is computed as half the D-weighted Euclidean distance of the standardised variables,
||X~ - Y~||_D / 2 (the same number, since ||X~ - Y~||^2 = 2 (1 - rho)): rewards equal up to shaping
then give ~1e-14 (measured on four rooms), where sqrt(1 - rho) of a rho rounded below 1 gives
~1e-8.

Undefined correlation: a variable constant on the coverage's support (a constant reward, or one
that is a constant plus potential shaping, or a coverage of a single transition) has no
correlation with anything; the distance is then nan. "Constant" is up to rounding: a weighted
standard deviation at most `rtol` (1e-12) times the variable's scale — for EPIC the largest
|R(s, a, s')| of the reward table, since canonicalisation leaves only rounding noise of that
size in place of a shaped constant.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

DEGENERATE_RTOL = 1e-12


def _check_distribution(p: np.ndarray, shape: tuple[int, ...], what: str) -> np.ndarray:
    """p as float, checked to have `shape`, non-negative finite entries and a sum of 1 (to 1e-8)."""
    p = np.asarray(p, dtype=float)
    if p.shape != shape:
        raise ValueError(f"{what} has shape {p.shape}, expected {shape}")
    if not np.all(np.isfinite(p)) or np.any(p < 0):
        raise ValueError(f"{what} has negative or non-finite weights")
    if abs(p.sum() - 1.0) > 1e-8:
        raise ValueError(f"{what} sums to {p.sum()!r}, not 1")
    return p


def _reward_shape(reward: np.ndarray) -> tuple[int, int]:
    """(S, A) of a reward table (S, A) or (S, A, S); ValueError otherwise or when not finite."""
    if reward.ndim not in (2, 3) or (reward.ndim == 3 and reward.shape[2] != reward.shape[0]):
        raise ValueError(f"a reward is (S, A) or (S, A, S), got shape {reward.shape}")
    if not np.all(np.isfinite(reward)):
        raise ValueError("the reward has non-finite entries")
    return reward.shape[0], reward.shape[1]


def canonicalise(
    reward: np.ndarray,
    gamma: float,
    state_dist: np.ndarray | None = None,
    action_dist: np.ndarray | None = None,
) -> np.ndarray:
    """The canonically shaped reward C_{D_S, D_A}(R) (S, A, S) of Gleave et al. 2021, Definition 4.1,
    exactly: C(s, a, s') = R(s, a, s') + gamma m(s') - m(s) - gamma D_S . m with
    m(x) = sum_{a, s'} D_A(a) D_S(s') R(x, a, s').

    reward: (S, A) R(s, a) or (S, A, S) R(s, a, s'); gamma in [0, 1]; state_dist D_S (S,) and
    action_dist D_A (A,), uniform when None (the paper's tabular experiments)."""
    reward = np.asarray(reward, dtype=float)
    n_states, n_actions = _reward_shape(reward)
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma is {gamma}, not in [0, 1]")
    d_s = np.full(n_states, 1.0 / n_states) if state_dist is None else state_dist
    d_a = np.full(n_actions, 1.0 / n_actions) if action_dist is None else action_dist
    d_s = _check_distribution(d_s, (n_states,), "state_dist")
    d_a = _check_distribution(d_a, (n_actions,), "action_dist")
    if reward.ndim == 2:
        m = reward @ d_a  # R independent of s': E_{S'} drops out
        r3 = reward[:, :, None]
    else:
        m = np.einsum("xas,a,s->x", reward, d_a, d_s)
        r3 = reward
    return r3 + (gamma * m[None, None, :] - m[:, None, None] - gamma * (d_s @ m))


def _standardised(x: np.ndarray, w: np.ndarray, scale: float, rtol: float) -> np.ndarray | None:
    """(x - E_w x) / std_w(x), or None when std_w(x) <= rtol * scale (x constant up to rounding)."""
    centred = x - w @ x
    std = np.sqrt(w @ centred**2)
    if not std > rtol * scale:
        return None
    return centred / std


def _weighted_distance(
    x: np.ndarray, y: np.ndarray, w: np.ndarray, x_scale: float, y_scale: float, rtol: float
) -> float:
    """||x~ - y~||_w / 2 = sqrt(1 - rho_w(x, y)) / sqrt(2) on flat arrays (w renormalised to sum to
    exactly 1); nan if either is constant."""
    w = w / w.sum()
    xs, ys = _standardised(x, w, x_scale, rtol), _standardised(y, w, y_scale, rtol)
    if xs is None or ys is None:
        return float("nan")
    return float(min(np.sqrt(w @ (xs - ys) ** 2) / 2.0, 1.0))


def _support(weights: np.ndarray) -> np.ndarray:
    """Flat indices of the positive weights."""
    return np.flatnonzero(weights.ravel() > 0)


def pearson_distance(
    x: np.ndarray, y: np.ndarray, weights: np.ndarray | None = None, *, rtol: float = DEGENERATE_RTOL
) -> float:
    """The weighted Pearson distance D_rho(X, Y) = sqrt(1 - rho(X, Y)) / sqrt(2) (Gleave et al. 2021,
    section 4) of the random variables taking values x and y (same shape) with probabilities
    `weights` (same shape, non-negative, summing to 1; uniform when None). In [0, 1].

    nan when x or y is constant on the weights' support: its weighted standard deviation at most
    rtol times its largest |value| there."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.shape != y.shape:
        raise ValueError(f"x has shape {x.shape}, y {y.shape}")
    w = np.full(x.shape, 1.0 / max(x.size, 1)) if weights is None else weights
    w = _check_distribution(w, x.shape, "weights")
    keep = _support(w)
    xk, yk, wk = x.ravel()[keep], y.ravel()[keep], w.ravel()[keep]
    return _weighted_distance(xk, yk, wk, np.abs(xk).max(), np.abs(yk).max(), rtol)


def uniform_coverage(n_states: int, n_actions: int) -> np.ndarray:
    """(S, A, S) the uniform distribution over all transitions (s, a, s')."""
    return np.full((n_states, n_actions, n_states), 1.0 / (n_states * n_actions * n_states))


def transition_coverage(state_action_dist: np.ndarray, transitions: np.ndarray) -> np.ndarray:
    """(S, A, S) coverage D(s, a, s') = d(s, a) P(s' | s, a): the transitions the dynamics produce
    from a state-action distribution d (S, A) (e.g. a policy's occupancy); transitions P (S, A, S)
    with rows summing to 1."""
    transitions = np.asarray(transitions, dtype=float)
    if transitions.ndim != 3 or transitions.shape[2] != transitions.shape[0]:
        raise ValueError(f"transitions are (S, A, S), got shape {transitions.shape}")
    n_states, n_actions = transitions.shape[:2]
    d = _check_distribution(state_action_dist, (n_states, n_actions), "state_action_dist")
    if np.any(transitions < 0) or not np.allclose(transitions.sum(axis=2), 1.0, rtol=0, atol=1e-8):
        raise ValueError("transitions' rows are not distributions over next states")
    return d[:, :, None] * transitions


def empirical_coverage(
    states: np.ndarray, actions: np.ndarray, next_states: np.ndarray, n_states: int, n_actions: int
) -> np.ndarray:
    """(S, A, S) coverage of observed transitions (n,) each (e.g. the demonstrations' own): the
    fraction of the n transitions that are (s, a, s')."""
    s, a, s2 = (np.asarray(v, dtype=np.int64) for v in (states, actions, next_states))
    if not s.shape == a.shape == s2.shape or s.ndim != 1 or s.size == 0:
        raise ValueError("states, actions and next states are non-empty (n,) arrays of one length n")
    states_ok = np.all((0 <= s) & (s < n_states) & (0 <= s2) & (s2 < n_states))
    if not (states_ok and np.all((0 <= a) & (a < n_actions))):
        raise ValueError("a state or action index out of range")
    flat = np.ravel_multi_index((s, a, s2), (n_states, n_actions, n_states))
    counts = np.bincount(flat, minlength=n_states * n_actions * n_states)
    return (counts / s.size).reshape(n_states, n_actions, n_states)


def epic_distance(
    r_a: np.ndarray,
    r_b: np.ndarray,
    *,
    gamma: float,
    coverage: np.ndarray | None = None,
    state_dist: np.ndarray | None = None,
    action_dist: np.ndarray | None = None,
    rtol: float = DEGENERATE_RTOL,
) -> float:
    """EPIC(R_A, R_B) = D_rho(C(R_A), C(R_B)) under the coverage D (Gleave et al. 2021, section 4):
    the Pearson distance of the canonically shaped rewards (`canonicalise`, D_S = state_dist and
    D_A = action_dist, uniform when None) over transitions (s, a, s') ~ D. In [0, 1].

    r_a, r_b: (S, A) or (S, A, S) rewards of one MDP (either form, mixed); coverage (S, A, S)
    non-negative summing to 1, uniform over all (s, a, s') when None (`uniform_coverage`; see
    `transition_coverage`, `empirical_coverage` for the others).

    nan when either canonical reward is constant on the coverage's support (the reward is a
    constant plus potential shaping there, e.g. a constant reward, or the coverage holds one
    transition): its D-weighted standard deviation at most rtol times its largest |R(s, a, s')|."""
    r_a, r_b = np.asarray(r_a, dtype=float), np.asarray(r_b, dtype=float)
    shape_a, shape_b = _reward_shape(r_a), _reward_shape(r_b)
    if shape_a != shape_b:
        raise ValueError(f"the rewards are of {shape_a} and {shape_b} (states, actions)")
    n_states, n_actions = shape_a
    cov = uniform_coverage(n_states, n_actions) if coverage is None else coverage
    cov = _check_distribution(cov, (n_states, n_actions, n_states), "coverage")
    keep = _support(cov)
    w = cov.ravel()[keep]
    ca = canonicalise(r_a, gamma, state_dist, action_dist).ravel()[keep]
    cb = canonicalise(r_b, gamma, state_dist, action_dist).ravel()[keep]
    return _weighted_distance(ca, cb, w, np.abs(r_a).max(), np.abs(r_b).max(), rtol)


def reward_table_of(
    model: Mapping[int, Mapping[int, Sequence[tuple]]] | Sequence[Sequence[Sequence[tuple]]],
    n_states: int,
    n_actions: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Transitions P (S, A, S) and reward R (S, A, S) of a gymnasium toy-text model
    (`env.unwrapped.P`: model[s][a] a list of (probability, next state, reward, terminated)).

    R(s, a, s') is the expected reward of the outcomes of (s, a) that reach s' (outcomes listed
    more than once are summed); at a next state that (s, a) cannot reach, the expected reward of
    (s, a), sum_k p_k r_k (canonicalisation reads R there; the coverage of `transition_coverage`
    gives it no weight of its own). Termination is not part of a reward and is dropped."""
    P = np.zeros((n_states, n_actions, n_states))
    pr = np.zeros((n_states, n_actions, n_states))  # sum of probability * reward per s'
    for s in range(n_states):
        for a in range(n_actions):
            for prob, s2, r, *_ in model[s][a]:
                P[s, a, s2] += prob
                pr[s, a, s2] += prob * r
    if not np.allclose(P.sum(axis=2), 1.0, rtol=0, atol=1e-8):
        raise ValueError("the model's outcome probabilities of some (s, a) do not sum to 1")
    expected = pr.sum(axis=2, keepdims=True)
    reached = P > 0
    R = np.where(reached, pr / np.where(reached, P, 1.0), expected)
    return P, R
