"""Reading a user's demonstrations (`ocrirl demos import`): a plain `.npz` of documented arrays,
or a local Minari dataset (the Farama standard for offline RL data; `read_minari`).

The file is data, never code: `numpy.load(..., allow_pickle=False)` refuses object arrays. Every
key, shape, dtype and range is checked here, and each problem is one `ArtifactError` naming the
array and its first bad entry, before anything is fitted or written.

Arrays (T steps in N episodes, stored episode after episode):

- `offsets` (N + 1,) int: where each episode starts in the step arrays, from 0 to T, increasing
  (no empty episode);
- `states` (T,) int: state indices 0..S-1 (tabular), or (T, d) float: continuous states (then
  `final_states` is (N, d) and `state_bounds` (d, 2) may give the state box; default the data's,
  a constant dimension widened by 1 either side);
- `actions` (T,) int: action indices 0..A-1 (discrete actions only);
- `options` (T,) int, optional: the option executing at each step, 0..K-1; without it every step
  belongs to one option (the CR-IRL case);
- `option_terminations` (T,) bool, optional: true where an option was (re)chosen at that step;
  each episode's first step always chooses one, so the flag there carries no information and is
  taken as true whatever it says (recorders write false at reset, where no option ran before);
  without it, true where `options` changes and at each episode's first step (a re-choice of the
  same option is then invisible);
- `rewards` (T,) float, optional: the environment's rewards (kept for reference, never used);
- `final_states` (N,) int, optional: the state after each episode's last step (default: its last
  state); `terminated` (N,) bool, optional: the episode ended in an absorbing state. Without it
  (and without `terminations`) the episodes' lengths tell (`ends_by_length`): where several
  episodes stop at the longest length, that is a time limit and they were truncated, every
  other episode ended in an absorbing state; where every episode has one length (or there is
  one episode) they cannot tell, and the import is refused unless `--episode-ends absorbed` or
  `truncated` says;
- `terminations`, `truncations` (T,) bool, optional: Minari's (and gymnasium's) per-step episode
  ends, in place of `offsets` and `terminated`: an episode ends at each step where either is
  true (the last step must be one), and it ended in an absorbing state where `terminations` is
  true there; given beside `offsets`, they must agree with it;
- `state_features` (S, f) float, optional: features of each state; the expert's policies and
  terminations are then fitted linear in them (a smaller policy class than tabular, which with a
  near-deterministic expert leaves no compatible Q-feature: docs/choices.md, Phase 1);
- `n_states`, `n_actions`, optional scalars: the sizes when some states or actions were never
  visited (default: one more than the largest index; `--n-states`/`--n-actions` override).
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from schemas.artifact import ArtifactError
from stages.learners.rollouts import Demonstrations

REQUIRED = ("states", "actions")
OPTIONAL = (
    "offsets",
    "terminations",
    "truncations",
    "options",
    "option_terminations",
    "rewards",
    "final_states",
    "terminated",
    "n_states",
    "n_actions",
    "state_features",
    "state_bounds",
)


def read_demonstrations(path: str | Path) -> tuple[dict[str, np.ndarray], str]:
    """(arrays, format): a Minari dataset folder ("minari") or an .npz file ("npz")."""
    return (read_minari(path), "minari") if Path(path).is_dir() else (read_npz(path), "npz")


def read_state_features(path: str | Path) -> np.ndarray:
    """The (S, f) state features of `demos import --state-features`: an .npy file, or an .npz
    holding one array `state_features`; ArtifactError otherwise."""
    if Path(path).suffix.lower() == ".npz":
        arrays = read_npz(path, required=("state_features",), optional=())
        return arrays["state_features"]
    try:
        return np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise ArtifactError(f"'{path}' does not exist") from None
    except (ValueError, OSError, EOFError) as e:
        raise ArtifactError(f"'{path}' is not a readable .npy file of plain numbers ({e})") from None


def read_npz(
    path: str | Path, *, required: tuple[str, ...] = REQUIRED, optional: tuple[str, ...] = OPTIONAL
) -> dict[str, np.ndarray]:
    """The arrays of an .npz file; ArtifactError if it cannot be read, holds objects or misses a
    required array or holds one this format does not know."""
    if Path(path).is_file() and not zipfile.is_zipfile(path):
        raise ArtifactError(f"'{path}' is not a readable .npz file (not a zip archive of arrays)")
    try:
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
    except FileNotFoundError:
        raise ArtifactError(f"'{path}' does not exist") from None
    except ValueError as e:
        if "allow_pickle" in str(e):
            raise ArtifactError(f"'{path}' holds Python objects; store plain numeric arrays") from None
        raise ArtifactError(f"'{path}' is not a readable .npz file ({e})") from None
    except (OSError, zipfile.BadZipFile, EOFError) as e:
        raise ArtifactError(f"'{path}' is not a readable .npz file ({e})") from None
    missing = [k for k in required if k not in arrays]
    if missing:
        also = f" (and optionally {', '.join(optional)})" if optional else ""
        raise ArtifactError(
            f"'{path}' has no array {', '.join(repr(k) for k in missing)}: it must hold "
            f"{', '.join(required)}{also}"
        )
    unknown = sorted(set(arrays) - set(required) - set(optional))
    if unknown:
        raise ArtifactError(
            f"'{path}' holds unknown array(s) {', '.join(repr(k) for k in unknown)}: the known ones are "
            f"{', '.join(required + optional)}"
        )
    return arrays


MINARI_OPTION = "option"  # step-info key: the option acting at the state the info comes with
MINARI_OPTION_TERMINATED = "option_terminated"  # step-info key: an option was (re)chosen there


def read_minari(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of `read_npz`'s format from a local Minari dataset folder (the one holding
    `data/`, or `data/` itself); nothing is downloaded.

    Per episode Minari stores T + 1 observations (the last is the state after the last step:
    `final_states`), T actions, terminations and truncations (`terminated` is the last
    termination), rewards, and with `record_infos` T + 1 step infos: the info that comes with
    observation t may hold `option` (the option acting at step t) and `option_terminated`
    (true where an option was (re)chosen at step t). Discrete observation and action spaces give
    `n_states` and `n_actions`."""
    try:
        import minari
    except ImportError:
        raise ArtifactError(
            "reading a Minari dataset needs the minari package: pip install -e '.[gym]'"
        ) from None
    folder = Path(path)
    data = folder / "data" if (folder / "data" / "metadata.json").is_file() else folder
    if not (data / "metadata.json").is_file():
        raise ArtifactError(
            f"'{path}' is neither an .npz file nor a Minari dataset folder (no data/metadata.json)"
        )
    try:
        dataset = minari.MinariDataset(data)
        episodes = list(dataset.iterate_episodes())
    except Exception as e:  # a broken dataset: minari's own exceptions vary by storage backend
        raise ArtifactError(f"'{path}' is not a readable Minari dataset ({type(e).__name__}: {e})") from None
    if not episodes:
        raise ArtifactError(f"'{path}' holds no episode: offsets must describe N >= 1 episodes")
    obs = [np.asarray(e.observations) for e in episodes]
    if any(not isinstance(o, np.ndarray) or o.dtype == object for o in obs):
        raise ArtifactError(
            "the dataset's observations are not arrays (dict or tuple spaces are not supported)"
        )
    lengths = [_minari_steps(i, e) for i, e in enumerate(episodes)]
    for name, arrays_of in (("observations", obs), ("actions", [np.asarray(e.actions) for e in episodes])):
        shapes = sorted({a.shape[1:] for a in arrays_of})
        if len(shapes) > 1:
            raise ArtifactError(
                f"the episodes' {name} differ in shape: one entry is {shapes[0]} and another {shapes[1]}"
            )
    arrays = {
        "offsets": np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        "states": np.concatenate([o[:-1] for o in obs]),
        "actions": np.concatenate([np.asarray(e.actions) for e in episodes]),
        "rewards": np.concatenate([np.asarray(e.rewards, float) for e in episodes]),
        "final_states": np.array([o[-1] for o in obs]),
        "terminated": np.array([bool(np.asarray(e.terminations)[-1]) for e in episodes]),
    }
    infos = [e.infos or {} for e in episodes]
    for key, name in ((MINARI_OPTION, "options"), (MINARI_OPTION_TERMINATED, "option_terminations")):
        present = [key in i for i in infos]
        if any(present) and not all(present):
            raise ArtifactError(
                f"the step infos hold '{key}' in some episodes only: label every episode or none"
            )
        if all(present):
            labels = [np.asarray(i[key]) for i in infos]
            for e, (x, n) in enumerate(zip(labels, lengths, strict=True)):
                if x.ndim != 1 or len(x) < n:
                    raise ArtifactError(
                        f"episode {e}: the step infos' '{key}' has shape {x.shape}, expected one entry per "
                        f"observation ({n + 1},)"
                    )
            arrays[name] = np.concatenate([x[:n] for x, n in zip(labels, lengths, strict=True)])
    box = dataset.observation_space
    if (
        hasattr(box, "low")
        and np.ndim(box.low) == 1
        and np.isfinite(box.low).all()
        and np.isfinite(box.high).all()
    ):
        arrays["state_bounds"] = np.stack([box.low, box.high], axis=1).astype(float)
    for space, name in ((dataset.observation_space, "n_states"), (dataset.action_space, "n_actions")):
        if hasattr(space, "n"):
            if int(getattr(space, "start", 0)) != 0:
                raise ArtifactError(f"the dataset's {space} does not start at 0: indices must be 0..n-1")
            arrays[name] = np.asarray(int(space.n))
    return arrays


def _minari_steps(i: int, episode) -> int:
    """The number of steps of Minari episode i; ArtifactError unless it has at least one and its
    observations are arrays of one more entry, its actions, rewards and terminations one each."""
    actions = np.asarray(episode.actions)
    if actions.ndim == 0 or len(actions) == 0:
        raise ArtifactError(
            f"episode {i} has no step (actions of shape {actions.shape}): offsets must increase "
            "(no empty episode)"
        )
    n = len(actions)
    for name, want in (("observations", n + 1), ("rewards", n), ("terminations", n)):
        x = np.asarray(getattr(episode, name))
        if x.ndim == 0 or len(x) != want or (name != "observations" and x.ndim != 1):
            raise ArtifactError(
                f"episode {i}: {name} has shape {x.shape}, expected {want} entries for {n} steps"
            )
    return n


def _integers(name: str, x: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    if x.dtype.kind == "f":
        if name == "actions":
            raise ArtifactError(
                "actions are floats: continuous actions are not supported (ocrirl's policy classes "
                "take discrete actions); store action indices 0..A-1 as integers"
            )
        if name == "states":
            raise ArtifactError(
                f"states are floats of shape {x.shape}: store state indices 0..S-1 as integers (T,), "
                "or continuous states as float vectors (T, d)"
            )
    if x.dtype.kind not in "iu" or x.shape != shape:
        raise ArtifactError(f"{name} must be integers of shape {shape}, got {x.dtype} {x.shape}")
    return x.astype(np.int64)


def _bools(name: str, x: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    if x.dtype.kind != "b" or x.shape != shape:
        raise ArtifactError(f"{name} must be booleans of shape {shape}, got {x.dtype} {x.shape}")
    return x


def _first_bad(name: str, bad: np.ndarray, values: np.ndarray, what: str) -> None:
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ArtifactError(f"{name}[{i}] = {values[i]}: {what}")


def _size(arrays: dict, name: str, given: int | None, largest: int) -> int:
    """S or A: the option, else the file's scalar, else one more than the largest index."""
    if given is None and name in arrays:
        x = arrays[name]
        if x.shape != () or x.dtype.kind not in "iu" or int(x) <= 0:
            raise ArtifactError(f"{name} must be a positive integer scalar, got {x.dtype} {x.shape} {x}")
        given = int(x)
    size = largest + 1 if given is None else given
    if largest >= size:
        raise ArtifactError(f"{name} is {size} but an index {largest} occurs: raise {name}")
    return size


def episode_ends(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """`offsets` (N + 1,) and `terminated` (N,) from Minari's per-step `terminations` and
    `truncations` (T,) bool, when the arrays hold either: an episode ends at every step where one
    is true, and ended in an absorbing state where `terminations` is. Beside `offsets` they
    must agree with it. {} when neither is given; ArtifactError for the first problem."""
    given = [k for k in ("terminations", "truncations") if k in arrays]
    if not given:
        if "offsets" not in arrays:
            raise ArtifactError(
                "the demonstrations have no array 'offsets': give offsets (N + 1,), or Minari's "
                "per-step terminations and truncations (T,)"
            )
        return {}
    T = len(arrays["actions"]) if np.ndim(arrays["actions"]) >= 1 else 0
    ends = {k: _bools(k, arrays[k], (T,)) for k in given}
    absorbing = ends.get("terminations", np.zeros(T, bool))
    end = absorbing | ends.get("truncations", np.zeros(T, bool))
    if T == 0 or not end[-1]:
        raise ArtifactError(
            f"{' and '.join(given)}: the last step ({T - 1}) must end an episode (terminated or truncated)"
        )
    offsets = np.concatenate([[0], np.flatnonzero(end) + 1]).astype(np.int64)
    if "offsets" in arrays and not np.array_equal(np.asarray(arrays["offsets"]), offsets):
        raise ArtifactError(
            f"offsets disagree with {' and '.join(given)}: give one of them, or make the episodes' "
            "last steps the steps where an episode ends"
        )
    terminated = absorbing[offsets[1:] - 1]
    if "terminated" in arrays and not np.array_equal(np.asarray(arrays["terminated"]), terminated):
        raise ArtifactError("terminated disagrees with terminations at the episodes' last steps: give one")
    return {"offsets": offsets, "terminated": terminated}


TIME_LIMIT_SHARE = 0.1  # episodes at the longest length that show a time limit: this share, and two


def ends_by_length(lengths: np.ndarray) -> tuple[np.ndarray, int | None]:
    """(absorbed (N,) bool, the time limit seen or None) of episodes of `lengths` (N,) whose file
    says nothing of how they ended: when at least two episodes, and TIME_LIMIT_SHARE of them, stop
    at the longest length, that length is a time limit — they were truncated, and the others,
    which ended before it, in an absorbing state; otherwise no time limit shows and every episode
    ended in an absorbing state (a cap would have stopped several). ArtifactError where the
    lengths cannot tell: one episode, or every episode as long as the others."""
    N, longest = len(lengths), int(lengths.max())
    at_limit = lengths == longest
    if N < 2 or at_limit.all():
        raise ArtifactError(
            f"the demonstrations do not say how their episodes end (no terminated array, and "
            f"{'the one episode' if N < 2 else f'all {N} episodes'} of {longest} steps): give terminated "
            "(N,) bool, or --episode-ends absorbed (each ended in an absorbing state: a goal, a fall) "
            "or truncated (each was cut: a time limit)"
        )
    if at_limit.sum() >= max(2, TIME_LIMIT_SHARE * N):
        return ~at_limit, longest
    return np.ones(N, dtype=bool), None


def episode_ends_of(
    arrays: dict[str, np.ndarray], lengths: np.ndarray, assume_ends: str | None
) -> tuple[np.ndarray, dict]:
    """(absorbed (N,) bool, a record of how it was told) from `terminated` (after `episode_ends`
    put Minari's per-step ends there), from the user's `assume_ends` ("absorbed" or "truncated":
    every episode; `--episode-ends`), or from the lengths (`ends_by_length`)."""
    N = len(lengths)
    if "terminated" in arrays:
        if assume_ends is not None:
            raise ArtifactError(
                f"--episode-ends {assume_ends}: the demonstrations say how each episode ended "
                "(terminated or terminations); drop the option"
            )
        absorbed, told, limit = _bools("terminated", arrays["terminated"], (N,)), "the data", None
    elif assume_ends is not None:
        if assume_ends not in ("absorbed", "truncated"):
            raise ArtifactError(f"--episode-ends {assume_ends}: choose absorbed or truncated")
        absorbed, told, limit = np.full(N, assume_ends == "absorbed"), "--episode-ends", None
    else:
        (absorbed, limit), told = ends_by_length(lengths), "the lengths"
    record = {"told_by": told, "absorbed": int(absorbed.sum()), "truncated": int(N - absorbed.sum())}
    return absorbed, record | ({"time_limit": limit} if limit is not None else {})


def tabular_demonstrations(
    arrays: dict[str, np.ndarray],
    *,
    n_states: int | None = None,
    n_actions: int | None = None,
    assume_ends: str | None = None,
) -> tuple[Demonstrations, int, int, bool, dict]:
    """(demonstrations, S, A, whether option labels were given, how the episodes ended:
    `episode_ends_of`) from the arrays of `read_npz`; ArtifactError for the first problem found."""
    arrays = arrays | episode_ends(arrays)
    offsets = arrays["offsets"]
    if offsets.dtype.kind not in "iu" or offsets.ndim != 1 or len(offsets) < 2:
        raise ArtifactError(
            f"offsets must be integers (N + 1,) with N >= 1 episodes, got {offsets.dtype} {offsets.shape}"
        )
    offsets = offsets.astype(np.int64)
    T = int(offsets[-1])
    if offsets[0] != 0 or T <= 0:
        raise ArtifactError(f"offsets must run from 0 to the number of steps, got {offsets[0]} ... {T}")
    _first_bad("offsets", np.diff(offsets) <= 0, offsets[1:], "offsets must increase (no empty episode)")
    N = len(offsets) - 1
    state = _integers("states", arrays["states"], (T,))
    action = _integers("actions", arrays["actions"], (T,))
    first = np.zeros(T, dtype=bool)
    first[offsets[:-1]] = True
    labelled = "options" in arrays
    option = _integers("options", arrays["options"], (T,)) if labelled else np.zeros(T, dtype=np.int64)
    if "option_terminations" in arrays:
        if not labelled:
            raise ArtifactError("option_terminations without options: add the options array or drop both")
        # an episode's first step always chooses an option: the flag there is implied
        termination = _bools("option_terminations", arrays["option_terminations"], (T,)) | first
    else:
        termination = first | np.concatenate([[True], option[1:] != option[:-1]])
    final_state = (
        _integers("final_states", arrays["final_states"], (N,))
        if "final_states" in arrays
        else state[offsets[1:] - 1]
    )
    absorbed, ends = episode_ends_of(arrays, np.diff(offsets), assume_ends)
    reward = np.zeros(T)
    if "rewards" in arrays:
        r = arrays["rewards"]
        if r.dtype.kind not in "iuf" or r.shape != (T,) or not np.isfinite(r).all():
            raise ArtifactError(f"rewards must be finite numbers of shape ({T},), got {r.dtype} {r.shape}")
        reward = r.astype(float)
    for name, x in (
        ("states", state),
        ("actions", action),
        ("options", option),
        ("final_states", final_state),
    ):
        _first_bad(name, x < 0, x, "indices start at 0")
    S = _size(arrays, "n_states", n_states, int(max(state.max(), final_state.max())))
    A = _size(arrays, "n_actions", n_actions, int(action.max()))
    K = int(option.max()) + 1
    present = np.unique(option)  # not np.arange(K): K comes from the file, up to 2**63 - 1
    if len(present) < K:
        gaps = np.flatnonzero(present != np.arange(len(present)))
        unused = int(gaps[0]) if len(gaps) else len(present)
        raise ArtifactError(f"options: option {unused} never occurs; number the options 0..K-1 that do")
    if "state_features" in arrays:
        f = arrays["state_features"]
        if f.dtype.kind not in "iuf" or f.ndim != 2 or f.shape[0] != S or not np.isfinite(f).all():
            raise ArtifactError(
                f"state_features must be finite numbers of shape ({S}, f), one row per state, got "
                f"{f.dtype} {f.shape}"
            )
    demos = Demonstrations(
        offsets=offsets,
        option=option,
        state=state,
        action=action,
        termination=termination,
        reward=reward,
        final_state=final_state,
        absorbed=absorbed,
    )
    return demos, S, A, labelled, ends


@dataclass(frozen=True)
class Imported:
    """Checked demonstrations: tabular (n_states, no bounds) or continuous (bounds (d, 2))."""

    demos: Demonstrations
    n_actions: int
    labelled: bool
    ends: dict  # how the episodes ended, and how that was told (`episode_ends_of`)
    n_states: int | None = None
    bounds: np.ndarray | None = None
    bounds_given: bool = (
        False  # the file's state_bounds (a Minari dataset's observation space), not the data's
    )

    @property
    def continuous(self) -> bool:
        return self.bounds is not None


def imported_demonstrations(
    arrays: dict[str, np.ndarray],
    *,
    n_states: int | None = None,
    n_actions: int | None = None,
    assume_ends: str | None = None,
) -> Imported:
    """Tabular demonstrations (`tabular_demonstrations`) or, for float states (T, d), continuous
    ones: the same checks of offsets, actions, options and terminations, finite states, and the
    state box; ArtifactError for the first problem found."""
    states = arrays["states"]
    if not (states.dtype.kind == "f" and states.ndim == 2):
        demos, S, A, labelled, ends = tabular_demonstrations(
            arrays, n_states=n_states, n_actions=n_actions, assume_ends=assume_ends
        )
        return Imported(demos, A, labelled, ends, n_states=S)
    if n_states is not None or "n_states" in arrays or "state_features" in arrays:
        raise ArtifactError(
            "continuous states (T, d) take no n_states or state_features: the features are RBFs of the state"
        )
    T, d = states.shape
    if not np.isfinite(states).all():
        _first_bad("states", ~np.isfinite(states).all(axis=1), states, "states must be finite")
    ints = dict(arrays) | {"states": np.zeros(T, np.int64)}
    ints.pop("final_states", None)
    demos, _, A, labelled, ends = tabular_demonstrations(ints, n_actions=n_actions, assume_ends=assume_ends)
    N = demos.n_trajectories
    if "final_states" in arrays:
        final = arrays["final_states"]
        if final.dtype.kind not in "iuf" or final.shape != (N, d) or not np.isfinite(final).all():
            raise ArtifactError(
                f"final_states must be finite numbers of shape ({N}, {d}), got {final.dtype} {final.shape}"
            )
        final = final.astype(float)
    else:
        final = states[demos.offsets[1:] - 1].astype(float)
    if "state_bounds" in arrays:
        bounds = arrays["state_bounds"]
        if bounds.dtype.kind not in "iuf" or bounds.shape != (d, 2) or not np.isfinite(bounds).all():
            raise ArtifactError(
                f"state_bounds must be finite numbers of shape ({d}, 2), got {bounds.dtype} {bounds.shape}"
            )
        bounds = bounds.astype(float)
        _first_bad("state_bounds", bounds[:, 0] >= bounds[:, 1], bounds.tolist(), "low must lie below high")
        seen = np.vstack([states, final])
        outside = ((seen < bounds[:, 0]) | (seen > bounds[:, 1])).any(axis=1)
        _first_bad("states", outside, seen.tolist(), f"lies outside state_bounds {bounds.tolist()}")
    else:
        seen = np.vstack([states, final])
        low, high = seen.min(axis=0), seen.max(axis=0)
        flat = high - low <= 0
        bounds = np.stack([np.where(flat, low - 1, low), np.where(flat, high + 1, high)], axis=1)
    demos = replace(demos, state=states.astype(float), final_state=final)
    return Imported(demos, A, labelled, ends, bounds=bounds, bounds_given="state_bounds" in arrays)
