"""`ocrirl demos import` (a user's .npz) through every stage, and `ocrirl export` of the reward.

The demonstrations are four rooms' own (through the command line), re-stored as the documented
.npz arrays; every exported value is checked against the artifact read with h5py directly.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from schemas.artifact import load_reward_model, load_reward_models, read_artifact
from stages.domains.four_rooms.world import FourRooms
from tests.cli.conftest import invoke, run_steps


@pytest.fixture(scope="module")
def four_rooms_demos(tmp_path_factory) -> dict[str, np.ndarray]:
    folder = tmp_path_factory.mktemp("source")
    run_steps(folder, [("demos.h5", ["demos", "four-rooms", "--episodes", "12", "--seed", "3"])])
    with h5py.File(folder / "demos.h5") as f:
        g = f["demos"]
        return {
            "offsets": g["offsets"][()],
            "states": g["state"][()],
            "actions": g["action"][()],
            "options": g["option"][()],
            "option_terminations": g["termination"][()],
            "rewards": g["reward"][()],
            "final_states": g["final_state"][()],
            "terminated": g["absorbed"][()],
        }


IMPORTED_STEPS = [
    ("phase1.h5", ["phase1"]),
    ("phase2.h5", ["phase2"]),
    ("reward.h5", ["select"]),
    ("model.h5", ["extend"]),
]


@pytest.fixture(scope="module")
def imported(tmp_path_factory, four_rooms_demos) -> Path:
    folder = tmp_path_factory.mktemp("imported")
    features = FourRooms().state_features("rooms-xy")
    np.savez(folder / "demos.npz", **four_rooms_demos, n_states=104, n_actions=4, state_features=features)
    result = invoke(["demos", "import", "demos.npz", "--out", "demos.h5"], folder)
    assert result.exit_code == 0, result.stderr
    steps = [
        (out, args + ["--in", prev])
        for (out, args), prev in zip(
            IMPORTED_STEPS, ["demos.h5", "phase1.h5", "phase2.h5", "reward.h5"], strict=True
        )
    ]
    for out, args in steps:
        result = invoke(args + ["--out", out], folder)
        assert result.exit_code == 0, (args, result.stderr)
    return folder


def test_imported_demonstrations_keep_every_step(imported, four_rooms_demos):
    with h5py.File(imported / "demos.h5") as f:
        g = f["demos"]
        for key, name in [
            ("offsets", "offsets"),
            ("states", "state"),
            ("actions", "action"),
            ("options", "option"),
        ]:
            np.testing.assert_array_equal(g[name][()], four_rooms_demos[key])
        np.testing.assert_array_equal(g["termination"][()], four_rooms_demos["option_terminations"])
        assert g["expert/theta"].shape == (4, 104, 4)


def test_fitted_tabular_expert_matches_the_empirical_frequencies(tmp_path):
    """With one option and tabular features the maximum-likelihood policy is the empirical
    action frequency at each visited state (counted by a loop), up to the small L2 penalty."""
    rng = np.random.default_rng(0)
    states = rng.integers(0, 5, size=400)
    actions = (states + rng.integers(0, 2, size=400)) % 3  # two actions per state, unequal counts
    actions[states == 0] = rng.choice(3, size=int((states == 0).sum()), p=[0.6, 0.3, 0.1])
    np.savez(tmp_path / "d.npz", offsets=np.array([0, 150, 400]), states=states, actions=actions)
    result = invoke(["demos", "import", "d.npz", "--out", "d.h5", "--l2", "1e-6"], tmp_path)
    assert result.exit_code == 0, result.stderr
    assert "CR-IRL" in result.stderr  # the summary says every step belongs to one option
    with h5py.File(tmp_path / "d.h5") as f:
        theta = f["demos/expert/theta"][()]
    assert theta.shape == (1, 5, 3)
    fitted = np.exp(theta[0] - theta[0].max(axis=1, keepdims=True))
    fitted /= fitted.sum(axis=1, keepdims=True)
    for s in range(5):
        counts = np.array([np.sum((states == s) & (actions == a)) for a in range(3)])
        np.testing.assert_allclose(fitted[s][counts > 0], counts[counts > 0] / counts.sum(), atol=5e-3)


def test_imported_reward_runs_every_stage_and_ranks_the_demonstrated_actions(imported, four_rooms_demos):
    """At every state of the .npz's demonstrations, the extended reward's highest action is one
    demonstrated there, and the only one at that value (counted by a loop over the .npz); the
    stage's own ranking says the same."""
    with h5py.File(imported / "model.h5") as f:
        assert sorted(f) == ["demos", "extend", "phase1", "phase2", "select"]
        reward = f["extend/reward"][()]
    assert reward.shape == (104, 4)
    states, actions = four_rooms_demos["states"], four_rooms_demos["actions"]
    visited = np.unique(states)
    assert len(visited) > 20
    for s in visited:
        best = np.flatnonzero(reward[s] == reward[s].max())
        assert len(best) == 1 and best[0] in actions[states == s], (s, reward[s], set(actions[states == s]))
    art = read_artifact(imported / "model.h5")
    assert art["demos"].params["domain"] == "tabular"
    assert art["extend"].info["ranking"]["ocr-irl"] == {"strict": 1.0, "tie": 0.0}
    result = invoke(["inspect", "model.h5"], imported)
    assert result.exit_code == 0 and "tabular" in result.stdout


def test_export_npz_and_csv_hold_the_artifact_reward(imported):
    assert invoke(["export", "--in", "model.h5", "--out", "r.npz"], imported).exit_code == 0
    assert invoke(["export", "--in", "model.h5", "--out", "r.csv"], imported).exit_code == 0
    with h5py.File(imported / "model.h5") as f:
        reward, visited = f["extend/reward"][()], f["extend/visited"][()]
        support = f["extend/controls/support"][()]
    with np.load(imported / "r.npz", allow_pickle=False) as z:
        np.testing.assert_array_equal(z["reward"], reward)
        np.testing.assert_array_equal(z["control_support"], support)
        assert str(z["domain"]) == "tabular" and str(z["source"]) == "ocr-irl"
    rows = (imported / "r.csv").read_text().splitlines()
    assert rows[0] == "state,action,reward,visited,support" and len(rows) == 1 + 104 * 4
    with np.load(imported / "r.npz", allow_pickle=False) as z:
        on_support = z["support"]
    for row in rows[1:]:
        s, a, r, v, u = row.split(",")
        assert float(r) == reward[int(s), int(a)] and int(v) == int(visited[:, int(s), int(a)].any())
        assert int(u) == int(on_support[int(s), int(a)])
    model = load_reward_model(imported / "model.h5")
    s, a = np.repeat(np.arange(104), 4), np.tile(np.arange(4), 104)
    np.testing.assert_array_equal(model(s, a), reward[s, a])
    for bad_s, bad_a, message in [
        (104, 0, r"states\[0\] = 104"),
        (0, 4, r"actions\[0\] = 4"),
        (-1, 0, "states"),
    ]:
        with pytest.raises(ValueError, match=message):
            model(np.array([bad_s]), np.array([bad_a]))


def test_the_exported_option_tables_merge_into_the_exported_reward(imported, four_rooms_demos):
    """The .npz's arrays rebuild each other: reward = sum_w pi_omega[:, w] reward_option[w]; at
    the demonstrated states `support` is the share test counted by a loop over the .npz's steps
    (a's share of option w's steps at s at least 1/A for some w), and the placed reward lies in
    the support's band [-2m, -m] exactly there (every demonstration reaches the goal: a seeker)."""
    assert invoke(["export", "--in", "model.h5", "--out", "c.npz"], imported).exit_code == 0
    with np.load(imported / "c.npz", allow_pickle=False) as z:
        reward, option, pi_omega, support = z["reward"], z["reward_option"], z["pi_omega"], z["support"]
        demonstrated = z["demonstrated"]
    assert option.shape == (4, 104, 4) and pi_omega.shape == (104, 4)
    np.testing.assert_allclose(np.einsum("sw,wsa->sa", pi_omega, option), reward, rtol=0, atol=1e-12)
    counts: dict[tuple[int, int], dict[int, int]] = {}
    for w, s, a in zip(
        four_rooms_demos["options"], four_rooms_demos["states"], four_rooms_demos["actions"], strict=True
    ):
        counts.setdefault((int(w), int(s)), {}).setdefault(int(a), 0)
        counts[int(w), int(s)][int(a)] += 1
    by_hand = np.zeros((104, 4), bool)
    for (_, s), actions in counts.items():
        for a, c in actions.items():
            by_hand[s, a] |= c / sum(actions.values()) >= 1 / 4
    rows = demonstrated.any(axis=1)
    np.testing.assert_array_equal(support[rows], by_hand[rows])
    m = 0.01
    assert np.all((reward[support] >= -2 * m - 1e-12) & (reward[support] <= -m + 1e-12))
    assert np.all(reward[~support] <= -3 * m + 1e-12)
    # at the demonstrated states every option's table is /extend's raw one under one positive
    # affine map per part (support or not), the merged reward's: each option's order is kept
    with h5py.File(imported / "model.h5") as f:
        raw = f["extend/reward_option"][()]
    for part in (support, ~support):
        mask = np.broadcast_to(part & rows[:, None], raw.shape)
        if np.ptp(raw[mask]) == 0:  # all filled (off the support): one value, mapped to one
            assert np.ptp(option[mask]) <= 1e-12
            continue
        slope, shift = np.polyfit(raw[mask], option[mask], 1)
        assert slope > 0
        np.testing.assert_allclose(option[mask], slope * raw[mask] + shift, rtol=0, atol=1e-12)


def demos_gamma(path: Path) -> float:
    """The discount /demos records (read with h5py from its JSON metadata)."""
    import json

    with h5py.File(path) as f:
        return json.loads(f["demos"].attrs["meta"])["info"]["domain"]["gamma"]


def test_every_reward_of_a_table_loads_by_its_label(imported):
    """load_reward_models gives the recovered reward and each stored control, equal to the
    datasets read with h5py; load_reward_model(which=) picks one, and refuses an unknown label."""
    models = load_reward_models(imported / "model.h5")
    assert list(models) == ["ocr-irl", "support", "negated", "log-likelihood"]
    s, a = np.repeat(np.arange(104), 4), np.tile(np.arange(4), 104)
    with h5py.File(imported / "model.h5") as f:
        tables = {"ocr-irl": f["extend/reward"][()]} | {
            c: f[f"extend/controls/{c}"][()] for c in ("support", "negated", "log-likelihood")
        }
    for label, table in tables.items():
        np.testing.assert_array_equal(models[label](s, a), table[s, a])
        np.testing.assert_array_equal(
            load_reward_model(imported / "model.h5", which=label)(s, a), table[s, a]
        )
        assert models[label].gamma == demos_gamma(imported / "model.h5")
    with pytest.raises(ValueError, match="holds the rewards ocr-irl, support, negated, log-likelihood"):
        load_reward_model(imported / "model.h5", which="sqil")


def test_every_reward_of_a_kernel_model_loads_with_the_demonstrations_discount(continuous):
    models = load_reward_models(continuous / "model.h5")
    assert list(models) == ["ocr-irl", "support", "negated"]
    with h5py.File(continuous / "model.h5") as f:
        values = {"ocr-irl": f["extend/values"][()]} | {
            c: f[f"extend/controls/{c}"][()] for c in ("support", "negated")
        }
    for label, model in models.items():
        np.testing.assert_array_equal(model.values, values[label])
        assert model.gamma == demos_gamma(continuous / "model.h5") == 0.99


def test_export_refuses_a_csv_of_a_kernel_model_and_unknown_suffixes(imported, continuous, tmp_path):
    """The continuous import's model is a kernel over support points (no table): its .csv is
    refused, in one line, and so is a suffix other than .npz or .csv for either model."""
    kernel = continuous / "model.h5"
    with h5py.File(kernel) as f:
        assert "values" in f["extend"] and "reward" not in f["extend"]
    for model, out, message in (
        (kernel, "r.csv", "export it to .npz"),
        (kernel, "r.txt", "writes .npz or .csv"),
        (imported / "model.h5", "r.txt", "writes .npz or .csv"),
    ):
        result = invoke(["export", "--in", str(model), "--out", out], tmp_path)
        lines = result.stderr.strip().splitlines()
        assert result.exit_code == 1 and len(lines) == 1 and message in lines[0], (out, result.stderr)
        assert not any(tmp_path.iterdir())


def _bad_inputs(good: dict[str, np.ndarray]):
    T, N = len(good["states"]), len(good["offsets"]) - 1
    yield "missing key", {k: v for k, v in good.items() if k != "actions"}, "has no array 'actions'"
    yield "unknown key", good | {"extra": np.zeros(3)}, "unknown array(s) 'extra'"
    yield "wrong shape", good | {"actions": good["actions"][:-1]}, f"actions must be integers of shape ({T},)"
    yield (
        "continuous actions",
        good | {"actions": good["actions"] + 0.5},
        "continuous actions are not supported",
    )
    yield "float indices", good | {"states": good["states"] + 0.5}, "store state indices 0..S-1 as integers"
    yield "state out of range", good | {"n_states": np.array(3)}, "n_states is 3 but an index"
    yield "negative option", good | {"options": good["options"] - 1}, "indices start at 0"
    yield "empty dataset", good | {"offsets": np.array([0])}, "N >= 1 episodes"
    yield (
        "empty episode",
        good | {"offsets": np.concatenate([[0, 0], good["offsets"][1:]])},
        "offsets must increase",
    )
    ends = np.zeros(T, bool)
    ends[good["offsets"][1:-1] - 1] = True  # every episode's end but the last
    yield "open last episode", good | {"truncations": ends}, "the last step"
    yield (
        "bad terminated",
        good | {"terminated": np.zeros(N + 1, bool)},
        f"terminated must be booleans of shape ({N},)",
    )
    yield "object array", good | {"rewards": np.array([None] * T, dtype=object)}, "holds Python objects"


@pytest.mark.parametrize("case", range(12))
def test_bad_imports_give_one_line_and_write_nothing(four_rooms_demos, tmp_path, case):
    name, arrays, message = list(_bad_inputs(four_rooms_demos))[case]
    np.savez(tmp_path / "bad.npz", **arrays)
    before = sorted(p.name for p in tmp_path.iterdir())
    result = invoke(["demos", "import", "bad.npz", "--out", "d.h5"], tmp_path)
    assert result.exit_code == 1, (name, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0], (name, result.stderr)
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_a_file_that_is_not_npz_is_refused(tmp_path):
    (tmp_path / "x.npz").write_bytes(b"not a zip")
    result = invoke(["demos", "import", "x.npz", "--out", "d.h5"], tmp_path)
    assert result.exit_code == 1 and "not a readable .npz" in result.stderr
    assert not (tmp_path / "d.h5").exists()


def continuous_npz(folder: Path, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """A noisy bang-bang expert on a 2-d state: action 2 where x0 > x1, else 0, 20% random."""
    T = 600
    states = rng.uniform(-1, 1, size=(T, 2))
    actions = np.where(states[:, 0] > states[:, 1], 2, 0)
    noisy = rng.random(T) < 0.2
    actions[noisy] = rng.integers(0, 3, size=int(noisy.sum()))
    arrays = {"offsets": np.arange(0, T + 1, 50), "states": states, "actions": actions}
    arrays["terminated"] = np.zeros(T // 50, bool)  # every episode cut at 50 steps
    np.savez(folder / "c.npz", **arrays)
    return arrays


@pytest.fixture(scope="module")
def continuous(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("continuous")
    continuous_npz(folder, np.random.default_rng(4))
    assert invoke(["demos", "import", "c.npz", "--out", "demos.h5"], folder).exit_code == 0
    previous = "demos.h5"
    for out, args in IMPORTED_STEPS:
        result = invoke(args + ["--in", previous, "--out", out], folder)
        assert result.exit_code == 0, (args, result.stderr)
        previous = out
    return folder


def test_continuous_import_runs_every_stage_and_exports_the_kernel_model(continuous):
    with h5py.File(continuous / "model.h5") as f:
        values, states = f["extend/values"][()], f["extend/support_states"][()]
        actions = f["extend/support_actions"][()]
        bounds = f["demos/state_bounds"][()]
    np.testing.assert_allclose(
        bounds, [[states[:, 0].min(), states[:, 0].max()], [states[:, 1].min(), states[:, 1].max()]]
    )
    assert invoke(["export", "--in", "model.h5", "--out", "m.npz"], continuous).exit_code == 0
    with np.load(continuous / "m.npz", allow_pickle=False) as z:
        np.testing.assert_array_equal(z["values"], values)
        np.testing.assert_array_equal(z["actions"], [0.0, 1.0, 2.0])
        np.testing.assert_array_equal(z["state_bounds"], bounds)
    result = invoke(["export", "--in", "model.h5", "--out", "m.csv"], continuous)
    assert result.exit_code == 1 and "export it to .npz" in result.stderr
    model = load_reward_model(continuous / "model.h5")
    model.k = 1  # one neighbour: the value of the point itself where the support test keeps it
    on = model.on_support(states, actions)
    assert 0.5 < on.mean() < 1.0  # the noisy actions are off the support
    np.testing.assert_array_equal(model(states, actions)[on], values[on])
    with pytest.raises(ValueError, match=r"actions\[0\] = 3 is not an action"):
        model(states[:1], np.array([3.0]))
    # a state outside the box is off the support (the fill value), not an error
    np.testing.assert_array_equal(model(bounds[:, 1][None] + 0.1, np.array([0.0])), [model.fill])


def test_continuous_bad_inputs_are_refused(tmp_path):
    good = continuous_npz(tmp_path, np.random.default_rng(5))
    cases = [
        (good | {"states": np.where(np.arange(600)[:, None] == 7, np.nan, good["states"])}, "states[7]"),
        (good | {"state_bounds": np.array([[0.0, 1.0], [-1.0, 1.0]])}, "lies outside state_bounds"),
        (good | {"state_bounds": np.array([[1.0, 0.0], [-1.0, 1.0]])}, "low must lie below high"),
        (good | {"n_states": np.array(4)}, "take no n_states"),
        (good | {"final_states": np.zeros((12, 3))}, "final_states must be finite numbers of shape (12, 2)"),
    ]
    for arrays, message in cases:
        np.savez(tmp_path / "bad.npz", **arrays)
        result = invoke(["demos", "import", "bad.npz", "--out", "d.h5"], tmp_path)
        assert result.exit_code == 1 and message in result.stderr, (message, result.stderr)
        assert not (tmp_path / "d.h5").exists()


@pytest.mark.parametrize(
    "largest, message",
    [(10**12, "option 4 never occurs"), (2**63 - 1, "option 4 never occurs"), (5, "option 4")],
)
def test_an_option_index_far_above_the_others_is_refused_in_one_line(
    four_rooms_demos, tmp_path, largest, message
):
    """Options 0..3 and one step labelled `largest`: the options missing between are named (found
    by fuzzing, issue 22: 10**12 was a MemoryError, the check listed every index up to it)."""
    options = four_rooms_demos["options"].copy()
    options[5] = largest
    np.savez(tmp_path / "bad.npz", **(four_rooms_demos | {"options": options}))
    result = invoke(["demos", "import", "bad.npz", "--out", "d.h5"], tmp_path)
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 1 and len(lines) == 1 and message in lines[0], result.stderr
    assert not (tmp_path / "d.h5").exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (["--complete", "optimal-value"], "needs the model"),
        (["--env", "FrozenLake-v1"], "--env is the model of --complete optimal-value"),
        (["--complete", "optimal-value", "--env", "FrozenLake-v1"], "has 16 states and 4 actions"),
    ],
)
def test_extend_completes_an_imported_table_only_on_a_model_that_fits(imported, tmp_path, args, message):
    result = invoke(["extend", "--in", str(imported / "reward.h5"), "--out", "m.h5", *args], tmp_path)
    assert result.exit_code != 0 and "internal error" not in result.stderr
    assert message in " ".join(result.stderr.split()), result.stderr
    assert not (tmp_path / "m.h5").exists()


def test_four_rooms_exports_its_option_tables_as_extend_stored_them(pipeline, tmp_path):
    """Four rooms' merged reward is the plain merge of its option tables (no placement): the
    export keeps them bit for bit, with /phase1's policy over options that rebuilds the reward,
    and its support is the demonstrated pairs."""
    assert invoke(["export", "--in", str(pipeline / "model.h5"), "--out", "f.npz"], tmp_path).exit_code == 0
    with h5py.File(pipeline / "model.h5") as f:
        raw, reward, visited = f["extend/reward_option"][()], f["extend/reward"][()], f["extend/visited"][()]
        pi_omega = f["phase1/pi_omega_table"][()]
    with np.load(tmp_path / "f.npz", allow_pickle=False) as z:
        np.testing.assert_array_equal(z["reward_option"], raw)
        np.testing.assert_array_equal(z["pi_omega"], pi_omega)
        np.testing.assert_array_equal(z["support"], visited.any(axis=0))
        np.testing.assert_allclose(
            np.einsum("sw,wsa->sa", z["pi_omega"], z["reward_option"]), reward, atol=1e-12
        )


def test_a_continuous_import_shows_its_rbf_grid_and_state_box(tmp_path):
    """8-d states: the default grid falls back to 2 centres per dimension (5^8 would exceed
    1,024), and the summary says so; the state box is the data's range unless the file gives
    state_bounds, and says which."""
    from stages.domains.imported.continuous import rbf_grid_line, state_box_line

    rng = np.random.default_rng(0)
    T = 60
    states = rng.uniform(-1, 1, size=(T, 8))
    arrays = {"offsets": np.array([0, 30, 60]), "states": states, "actions": (states[:, 0] > 0).astype(int)}
    arrays["terminated"] = np.array([True, True])
    np.savez(tmp_path / "d.npz", **arrays)
    np.savez(tmp_path / "b.npz", **arrays, state_bounds=np.tile([-2.0, 2.0], (8, 1)))
    for name, told_by in (("d", "the demonstrations' range"), ("b", "the file's state_bounds")):
        result = invoke(["demos", "import", f"{name}.npz", "--out", f"{name}.h5"], tmp_path)
        assert result.exit_code == 0, result.stderr
        assert "RBF grid" in result.stderr and "state box" in result.stderr
        info = read_artifact(tmp_path / f"{name}.h5")["demos"].info
        with h5py.File(tmp_path / f"{name}.h5") as f:
            np.testing.assert_array_equal(info["state_box"], f["demos/state_bounds"][()])
        assert info["source"]["state_box"] == told_by and info["source"]["rbf_grid"] == "default"
        assert info["expert"]["rbf_per_dim"] == 2
    assert rbf_grid_line(2, 0.5, 8, "default") == (
        "2 per dimension: 2^8 = 256 centres and a constant, width 0.5 (scaled units); fewer than 5 per "
        "dimension, as 5^8 = 390,625 exceeds the default's 1,024 (--rbf-per-dim to choose)"
    )
    assert (
        rbf_grid_line(5, 0.5, 2, "default")
        == "5 per dimension: 5^2 = 25 centres and a constant, width 0.5 (scaled units)"
    )
    assert rbf_grid_line(3, 0.25, 2, "--rbf-per-dim").endswith(
        "width 0.25 (scaled units), as --rbf-per-dim says"
    )
    box = [[-1.2, 0.6], [-0.07, 0.07]]
    assert state_box_line(box, "the dataset's observation space") == (
        "[-1.2, 0.6] x [-0.07, 0.07] (the dataset's observation space)"
    )
    assert state_box_line([[0.0, 1.0]] * 6, None) == "[0, 1] x [0, 1] x [0, 1] x [0, 1] x ... (2 more)"
    result = invoke(["demos", "import", "d.npz", "--out", "e.h5", "--rbf-per-dim", "2"], tmp_path)
    assert read_artifact(tmp_path / "e.h5")["demos"].info["source"]["rbf_grid"] == "--rbf-per-dim"


def test_phase1_auto_stays_dense_where_no_q_feature_survives(tmp_path):
    """61 steps of 4-d states, 5^4 RBFs and 2 actions: k = 1,252 > n pins every point (p = 0),
    so the dense Hessian test has no work and auto keeps the dense path (it went reduced while
    its rule read n k^3); the warning names the RBF grid, not four rooms' options."""
    rng = np.random.default_rng(0)
    states = np.cumsum(rng.normal(0, 0.1, size=(61, 4)), axis=0)
    arrays = {
        "offsets": np.array([0, 20, 40, 61]),
        "states": states,
        "actions": (states[:, 0] > 0).astype(int),
    }
    np.savez(tmp_path / "d.npz", **arrays, terminated=np.ones(3, bool))
    assert invoke(["demos", "import", "d.npz", "--out", "d.h5"], tmp_path).exit_code == 0
    result = invoke(["phase1", "--in", "d.h5", "--out", "p.h5"], tmp_path)
    assert result.exit_code == 0, result.stderr
    info = read_artifact(tmp_path / "p.h5")["phase1"].info
    assert (info["path"], info["p"], info["n_theta"]) == ("dense", 0, 1252)
    assert info["auto"] == "the Hessian test's work p k^3 = 0 x 1,252^3 = 0, within 1e+11"
    text = " ".join(result.stderr.split())
    assert (
        "1,252 parameters for 61 points; try fewer RBF centres per dimension (demos import --rbf-per-dim)"
        in text
    )
    assert "rooms-xy" not in text
