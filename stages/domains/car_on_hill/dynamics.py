"""Car on the hill (Ernst, Geurts & Wehenkel 2005, appendix) as a batch simulator (SPEC section 7).

State (p, v), p in [-1, 1], v in [-3, 3]; action u in {-4, +4}; `Hill(p) = p^2 + p` for p < 0 and
`p / sqrt(1 + 5 p^2)` for p >= 0;
`dp/dt = v`, `dv/dt = u / (m (1 + H'^2)) - g H' / (1 + H'^2) - v^2 H' H'' / (1 + H'^2)`, m = 1,
g = 9.81. Each control step integrates 0.1 s with an adaptive Runge-Kutta method (Dormand-Prince
5(4), a step size per trajectory, vectorised over the batch); the new state is not clipped.
Then, in this order: reward -1 if p < -1 or |v| > 3, else +1 if p > 1 (both absorbing), else 0.
Discount 0.95, start (-0.5, 0), horizon 100.
States are arrays (B, 2); actions (B,) of -4.0 or +4.0.
"""

from __future__ import annotations

import numpy as np

MASS, GRAVITY = 1.0, 9.81
DT = 0.1
GAMMA = 0.95
HORIZON = 100
START = np.array([-0.5, 0.0])
ACTIONS = np.array([-4.0, 4.0])
BOUNDS = np.array([[-1.0, 1.0], [-3.0, 3.0]])
RTOL, ATOL = 1e-9, 1e-11


def hill(p: np.ndarray) -> np.ndarray:
    return np.where(p < 0, p**2 + p, p / np.sqrt(1 + 5 * p**2))


def hill_d1(p: np.ndarray) -> np.ndarray:
    """H'(p)."""
    return np.where(p < 0, 2 * p + 1, (1 + 5 * p**2) ** -1.5)


def hill_d2(p: np.ndarray) -> np.ndarray:
    """H''(p)."""
    return np.where(p < 0, 2.0, -15 * p * (1 + 5 * p**2) ** -2.5)


def acceleration(p: np.ndarray, v: np.ndarray, u: np.ndarray) -> np.ndarray:
    """dv/dt of Ernst et al. (2005)."""
    neg = p < 0
    q = 1 + 5 * p * p
    s = 1 / np.sqrt(q)
    h1 = np.where(neg, 2 * p + 1, s * s * s)  # H'(p)
    h2 = np.where(neg, 2.0, -15 * p * s**5)  # H''(p)
    denom = 1 + h1 * h1
    return (u / MASS - GRAVITY * h1 - v * v * h1 * h2) / denom


# Dormand-Prince 5(4) coefficients (Dormand & Prince 1980; Hairer, Norsett & Wanner, table 5.2).
_C = np.array([0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1, 1])
_A = [
    [],
    [1 / 5],
    [3 / 40, 9 / 40],
    [44 / 45, -56 / 15, 32 / 9],
    [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729],
    [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
    [35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84],
]
_B5 = np.array([35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0])
_B4 = np.array([5179 / 57600, 0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40])
_E = _B5 - _B4  # error estimate weights


def integrate(
    states: np.ndarray, actions: np.ndarray, dt: float = DT, *, rtol: float = RTOL, atol: float = ATOL
) -> np.ndarray:
    """The state after `dt` seconds of constant action, for a batch (B, 2) -> (B, 2).

    Adaptive Dormand-Prince 5(4) (first same as last) with a step size of its own for every
    trajectory, so a trajectory that crosses the kink of Hill'' at p = 0 does not slow the others
    down; error control per trajectory on max_i |err_i| / (atol + rtol |y_i|). One numpy iteration
    per Runge-Kutta step of the batch.
    """
    states = np.asarray(states, dtype=float)
    p, v = states[:, 0].copy(), states[:, 1].copy()
    u = np.broadcast_to(np.asarray(actions, float), p.shape).copy()
    t = np.zeros(len(p))
    h = np.full(len(p), dt / 4)
    kp1, kv1 = v.copy(), acceleration(p, v, u)  # derivative at the current state (FSAL)
    active = np.arange(len(p))
    for _ in range(100_000):
        if len(active) == 0:
            break
        pa, va, ua = p[active], v[active], u[active]
        ha = np.minimum(h[active], dt - t[active])
        kp, kv = [kp1[active]], [kv1[active]]
        for stage in range(1, 7):
            coef = _A[stage]
            pi = pa + ha * sum(c * k for c, k in zip(coef, kp, strict=False))
            vi = va + ha * sum(c * k for c, k in zip(coef, kv, strict=False))
            kp.append(vi)
            kv.append(acceleration(pi, vi, ua))
        p5, v5 = pi, vi  # the 7th stage is evaluated at the 5th-order solution
        ep = ha * sum(c * k for c, k in zip(_E, kp, strict=True))
        ev = ha * sum(c * k for c, k in zip(_E, kv, strict=True))
        err = np.maximum(
            np.abs(ep) / (atol + rtol * np.maximum(np.abs(pa), np.abs(p5))),
            np.abs(ev) / (atol + rtol * np.maximum(np.abs(va), np.abs(v5))),
        )
        ok = err <= 1.0
        done = active[ok]
        p[done], v[done] = p5[ok], v5[ok]
        kp1[done], kv1[done] = kp[6][ok], kv[6][ok]
        t[done] += ha[ok]
        factor = np.clip(0.9 * np.maximum(err, 1e-10) ** -0.2, 0.2, 5.0)
        h[active] = np.where(ok, np.maximum(ha, h[active]) * factor, ha * np.minimum(factor, 1.0))
        active = active[t[active] < dt * (1 - 1e-12)]
    else:  # pragma: no cover - a safeguard, not a code path
        raise RuntimeError("the ODE integration did not finish")
    return np.stack([p, v], axis=1)


def outcome(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reward and absorbing flag of arriving in `states` (B, 2): the rules in the SPEC's order."""
    p, v = states[:, 0], states[:, 1]
    fail = (p < -1) | (np.abs(v) > 3)
    win = ~fail & (p > 1)
    return np.where(fail, -1.0, np.where(win, 1.0, 0.0)), fail | win


def step(states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One control step of a batch: next states (B, 2), rewards (B,), absorbing flags (B,)."""
    nxt = integrate(states, actions)
    r, done = outcome(nxt)
    return nxt, r, done


def full_throttle_reaches_top(states: np.ndarray, horizon: int = HORIZON) -> np.ndarray:
    """(B,) bool: driving right at full throttle from each state reaches p > 1 without failing
    (the subgoal of option 1, SPEC section 7)."""
    s = np.asarray(states, float).copy()
    result = np.zeros(len(s), dtype=bool)
    alive = np.arange(len(s))
    for _ in range(horizon):
        if len(alive) == 0:
            break
        nxt, r, done = step(s[alive], np.full(len(alive), 4.0))
        result[alive[r > 0]] = True
        s[alive] = nxt
        alive = alive[~done]
    return result


def normalise(states: np.ndarray) -> np.ndarray:
    """Per-dimension scaling of (p, v) to [-1, 1] (p / 1, v / 3)."""
    return np.asarray(states, float) / np.array([1.0, 3.0])
