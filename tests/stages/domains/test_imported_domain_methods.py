"""What the imported domains (`TabularDomain`, `ContinuousDomain`) tell the command line, and what
they hand to the computations: every summary row and hint word for word, every refusal with its
message, every figure's data, and the arguments each stage passes on (the computations replaced
by recorders, so that a test needs no environment run and no learner)."""

from __future__ import annotations

import re
from types import SimpleNamespace

import numpy as np
import pytest

import stages.domains.imported.continuous as continuous
import stages.domains.imported.tabular as tabular
from stages.common.errors import UserError
from stages.domains.base import EvaluateOptions, Figure
from stages.method.fit import METHOD, method_summary
from stages.method.support import STEP_MARGIN, expert_policy, placed_point_values

TAB, CONT = tabular.TabularDomain(), continuous.ContinuousDomain()


class Group(SimpleNamespace):
    def __getitem__(self, key):
        return self.arrays[key]


def exactly(message: str) -> str:
    return "^" + re.escape(message) + "$"


class Recorder:
    """A stand-in for a computation: records its arguments, returns `result`."""

    def __init__(self, result=None) -> None:
        self.result, self.calls = result, []

    def __call__(self, *args, **kwargs):
        self.calls.append((args, kwargs))
        return self.result

    @property
    def args(self):
        assert len(self.calls) == 1, self.calls
        return self.calls[0]


ENDS = {
    "absorbed": 3,
    "truncated": 1,
    "told_by": "the data",
}  # episode_ends_line: "3 absorbed, 1 truncated (...)"


# --- tabular ---------------------------------------------------------------------------------


@pytest.mark.parametrize("labelled", [True, False])
def test_tabular_demos_summary(labelled):
    info = {
        "domain": {"n_states": 16, "n_actions": 4},
        "source": {"format": "npz", "option_labels": labelled, "episode_ends": ENDS},
        "expert": {"n_options": 2, "fitted": {"features": "given"}, "fit": METHOD},
        "n_trajectories": 4,
        "n_steps": 30,
        "steps_per_option": [20, 10],
    }
    title, rows = TAB.demos_summary(info)
    assert title == "demos import (npz)"
    labels = "from the data" if labelled else "none: one option (the CR-IRL case)"
    assert rows == [
        ("trajectories", 4),
        ("steps", 30),
        ("states / actions", "16 / 4"),
        ("options", f"2 ({labels})"),
        ("steps per option", [20, 10]),
        ("episode ends", "3 absorbed, 1 truncated (as the data say)"),
        ("expert", "Boltzmann, fitted by maximum likelihood (given features)"),
        ("expert fit", method_summary(METHOD)),
    ]
    del info["expert"]["fit"]
    assert TAB.demos_summary(info)[1][-1][0] == "expert"


def test_tabular_phase1_choices_and_hint():
    given, bare = SimpleNamespace(arrays={"state_features": 0}), SimpleNamespace(arrays={})
    assert TAB.phase1_choices(None, None, given) == (True, "given")
    assert TAB.phase1_choices(None, None, bare) == (False, "tabular")
    assert TAB.phase1_choices(None, "tabular", given) == (True, "tabular")
    assert TAB.phase1_choices(False, None, given) == (False, "tabular")
    assert TAB.phase1_choices(True, None, bare) == (True, "tabular")
    with pytest.raises(
        ValueError, match=exactly("--policy-features rbf: choose tabular or given (the imported features)")
    ):
        TAB.phase1_choices(None, "rbf", given)
    with pytest.raises(
        ValueError, match=exactly("--policy-features given: the imported file held no state_features")
    ):
        TAB.phase1_choices(None, "given", bare)
    assert TAB.no_feature_hint({}) == (
        "A tabular policy class pins every point of a near-deterministic expert; try state features "
        "(demos import --state-features, then --policy-features given) or a larger --rank-tol."
    )


@pytest.mark.parametrize("features, fit", [("tabular", True), ("given", True), ("tabular", False)])
def test_tabular_phase1_hands_the_expert_and_every_option_on(monkeypatch, features, fit):
    expert, run = Recorder("expert"), Recorder(({}, {}))
    monkeypatch.setattr(tabular, "tabular_expert", expert)
    monkeypatch.setattr(tabular, "phase1_tabular", run)
    monkeypatch.setattr(tabular, "demos_from", lambda arrays: ("steps of", arrays))
    S = 3
    arrays = {"expert/theta": 1, "expert/vartheta": 2, "expert/q_omega": 3, "state_features": np.ones((S, 2))}
    demos = Group(
        arrays=arrays,
        info={
            "expert": {"temperature": 0.5, "temperature_omega": 2.0},
            "domain": {"n_states": S, "gamma": 0.9},
        },
    )
    out = TAB.phase1(
        demos, features=features, fit_expert=fit, rank_tol=1e-3, l2=0.1, max_bytes=7, path="dense"
    )
    assert out == ({}, {})
    assert expert.args == ((1, 2, 3), {"temperature": 0.5, "temperature_omega": 2.0})
    args, kwargs = run.args
    assert args == (("steps of", arrays), "expert")
    policy = kwargs.pop("policy_features")
    assert kwargs == {"gamma": 0.9, "rank_tol": 1e-3, "l2": 0.1, "max_bytes": 7, "path": "dense"}
    if not fit:
        assert policy is None
    else:
        np.testing.assert_array_equal(
            policy, np.eye(S) if features == "tabular" else arrays["state_features"]
        )
    with pytest.raises(
        UserError, match=exactly("--policy-features given: the imported file held no state_features")
    ):
        TAB._features(Group(arrays={}), "given", S)


def test_tabular_extend_options_refused_with_their_reason():
    TAB.check_extend(fill="min", completion="none", support_radius=None, support_share=0.3)
    TAB.check_extend(fill="zero", completion="optimal-value", support_radius=None, support_share=None)
    for kwargs, message in (
        (dict(fill="knn"), "--fill knn does not apply to tabular: choose min, zero"),
        (
            dict(completion="exact"),
            "--complete exact: tabular has no known model to complete the reward with",
        ),
        (
            dict(support_radius=0.5),
            "--support-radius: tabular states have no distance; the share test applies",
        ),
        (dict(fill="zero", support_share=0.5), "--support-share is the support test of --fill min"),
    ):
        full = dict(fill="min", completion="none", support_radius=None, support_share=None) | kwargs
        with pytest.raises(ValueError, match=exactly(message)):
            TAB.check_extend(**full)
    TAB.check_completion_env("optimal-value", "FrozenLake-v1")
    TAB.check_completion_env("none", None)
    with pytest.raises(
        ValueError,
        match=exactly(
            "--complete optimal-value needs the model: name the toy-text environment with --env ID"
        ),
    ):
        TAB.check_completion_env("optimal-value", None)
    with pytest.raises(
        ValueError, match=exactly("--env is the model of --complete optimal-value; add it, or drop --env")
    ):
        TAB.check_completion_env("none", "FrozenLake-v1")


def test_tabular_reward_models_and_figures():
    reward, visited = np.arange(6.0).reshape(2, 3), np.zeros((2, 2, 3), bool)
    visited[1, 0, 2] = True
    g = Group(
        arrays={"reward": reward, "visited": visited, "controls/support": -reward},
        info={"controls": ["support"]},
        params={},
    )
    models = TAB.reward_models(g)
    assert set(models) == {"ocr-irl", "support"}
    np.testing.assert_array_equal(models["support"](np.array([1]), np.array([2])), [-5.0])
    figure = TAB.reward_figure({"extend": g})
    assert figure.kind == "reward_table" and figure.data.keys() == {"reward", "visited"}
    np.testing.assert_array_equal(figure.data["reward"], reward)
    np.testing.assert_array_equal(figure.data["visited"], [[False, False, True], [False, False, False]])
    ev = Group(
        arrays={"mean": 1, "std": 2},
        info={"labels": ["env reward", "ocr-irl"]},
        params={"runs": 3, "env": "FrozenLake-v1"},
    )
    assert TAB.evaluation_figure({"evaluate": ev}, EvaluateOptions()) == Figure(
        "learning_curves",
        {
            "mean": 1,
            "std": 2,
            "labels": ["env reward", "ocr-irl"],
            "runs": 3,
            "title": "FrozenLake-v1: SARSA, 3 runs",
            "ylabel": "return under the environment's reward",
        },
    )


def test_tabular_evaluation_parameters(monkeypatch):
    with pytest.raises(UserError, match=r"\(discrete observations and actions\)"):
        TAB.evaluate_params(EvaluateOptions())
    options = EvaluateOptions(
        env="FrozenLake-v1", episodes=7, alpha=0.3, temperature=0.2, gamma=0.9, max_steps=50
    )
    expected = {
        "env": "FrozenLake-v1",
        "episodes": 7,
        "alpha": 0.3,
        "temperature": 0.2,
        "gamma": 0.9,
        "max_steps": 50,
    }
    assert TAB.evaluate_params(options) == expected | {"runs": 10}
    assert TAB.evaluate_params(EvaluateOptions(**{**options.__dict__, "runs": 2})) == expected | {"runs": 2}
    check = Recorder()
    monkeypatch.setattr(tabular, "check_env", check)
    TAB.check_evaluation({"demos": Group(info={"domain": {"n_states": 16, "n_actions": 4}})}, options)
    assert check.args == (("FrozenLake-v1", 16, 4), {})


@pytest.mark.parametrize("placed, epic", [(True, {"uniform": {}}), (False, None)])
def test_tabular_evaluate_hands_every_table_and_reference_on(monkeypatch, placed, epic):
    """SARSA's configuration from the options, the tables from /extend (rescaled only when the
    extension did not place them against the absorbing value), EPIC and the table diagnostics with
    the demonstrations' discount, the references from the fitted expert's policy and their own
    generator; the info is the evaluation's, the references' scores, EPIC (when there is one) and
    the diagnostics."""
    from stages.learners.sarsa import SarsaConfig

    rng = np.random.default_rng(0)
    theta, q_omega = rng.normal(size=(2, 5, 3)), rng.normal(size=(5, 2))
    returns, terminated = rng.normal(size=(3, 2, 4)), rng.random((3, 2, 4)) < 0.5
    run = Recorder(({"returns": returns, "terminated": terminated}, {"labels": ["a", "b", "c"]}))
    epic_r, diag, refs = Recorder(epic), Recorder({"traps": 1}), Recorder({"random": 2})
    scores = Recorder({"normalised": 3})
    for name, fake in (
        ("env_evaluation", run),
        ("env_epic", epic_r),
        ("env_diagnostics", diag),
        ("tabular_references", refs),
        ("reference_scores", scores),
        ("demos_from", lambda arrays: ("steps", len(arrays))),
        ("training_tables", lambda g: tables),
        ("import_has_rewards", lambda g: ("rewards of", g)),
    ):
        monkeypatch.setattr(tabular, name, fake)
    demos = Group(
        arrays={"expert/theta": theta, "expert/q_omega": q_omega},
        info={"domain": {"gamma": 0.8}, "expert": {"temperature": 0.5, "temperature_omega": 2.0}},
    )
    ends = rng.random(5) < 0.5
    extend = Group(arrays={"ends": ends} if placed else {}, info={"termination": {}} if placed else {})
    tables = [("ocr-irl", extend), ("control: x", demos)]  # stand-ins, handed on as they are
    art = {"demos": demos, "extend": extend}
    options = EvaluateOptions(
        env="FrozenLake-v1", runs=2, episodes=4, alpha=0.3, temperature=0.2, gamma=0.9, max_steps=50
    )
    progress = Recorder()
    arrays, info = TAB.evaluate(art, options, seed=11, progress=progress)
    assert arrays == run.result[0]
    expected = {"labels": ["a", "b", "c"], "normalised": 3, "traps": 1} | ({"epic": epic} if epic else {})
    assert info == expected
    args, kwargs = run.args
    assert args == ("FrozenLake-v1", tables, SarsaConfig(2, 4, 0.3, 0.2, 0.9, 50))
    handed = kwargs.pop("ends")
    assert kwargs == {"seed": 11, "progress": progress, "rescale": not placed}
    if placed:  # every table pays for an ending the demonstrations did not show, the same one
        assert list(handed) == ["ocr-irl", "control: x"] and all(e is ends for e in handed.values())
    else:  # files without ends: every ending worth 0
        assert handed is None
    assert epic_r.args == (("FrozenLake-v1", tables, ("steps", 2)), {"gamma": 0.8})
    assert diag.args == (("FrozenLake-v1", art, tables), {"gamma": 0.8, "ends": ends if placed else None})
    args, kwargs = refs.args
    assert args[:2] == ("FrozenLake-v1", ("steps", 2))
    np.testing.assert_allclose(
        args[2], expert_policy(theta, q_omega, temperature=0.5, temperature_omega=2.0), rtol=1e-15
    )
    generator = kwargs.pop("rng")
    assert generator.integers(2**31) == np.random.default_rng([11, 1]).integers(2**31)
    assert kwargs == {"episodes": 100, "max_steps": 50, "has_rewards": ("rewards of", demos)}
    args, kwargs = scores.args
    assert args[0] is returns and args[1] is terminated and args[2:] == (["a", "b", "c"], {"random": 2})


# --- continuous ------------------------------------------------------------------------------


def test_rbf_grid_and_state_box_lines():
    assert continuous.rbf_grid_line(5, 0.5, 2, "default") == (
        "5 per dimension: 5^2 = 25 centres and a constant, width 0.5 (scaled units)"
    )
    assert continuous.rbf_grid_line(3, 0.25, 6, "default") == (
        "3 per dimension: 3^6 = 729 centres and a constant, width 0.25 (scaled units); fewer than 5 per "
        "dimension, as 5^6 = 15,625 exceeds the default's 1,024 (--rbf-per-dim to choose)"
    )
    assert continuous.rbf_grid_line(3, 0.5, 6, "--rbf-per-dim") == (
        "3 per dimension: 3^6 = 729 centres and a constant, width 0.5 (scaled units), as --rbf-per-dim says"
    )
    assert continuous.rbf_grid_line(5, 0.5, 3, None).endswith("(scaled units)")
    box = [[-1.2, 0.6], [-0.07, 0.07], [0.0, 1.0], [2.0, 3.0], [4.0, 5.0], [6.0, 7.0]]
    assert continuous.state_box_line(box[:2], "the file's state_bounds") == (
        "[-1.2, 0.6] x [-0.07, 0.07] (the file's state_bounds)"
    )
    assert continuous.state_box_line(box[:4], None) == "[-1.2, 0.6] x [-0.07, 0.07] x [0, 1] x [2, 3]"
    assert continuous.state_box_line(box, "the demonstrations' range") == (
        "[-1.2, 0.6] x [-0.07, 0.07] x [0, 1] x [2, 3] x ... (2 more) (the demonstrations' range)"
    )


@pytest.mark.parametrize("labelled", [True, False])
def test_continuous_demos_summary(labelled):
    info = {
        "domain": {"state_dim": 2, "n_actions": 3},
        "source": {
            "format": "minari",
            "option_labels": labelled,
            "episode_ends": ENDS,
            "rbf_grid": "default",
            "state_box": "the dataset's observation space",
        },
        "expert": {"n_options": 1, "rbf_per_dim": 5, "rbf_width": 0.5, "fit": METHOD},
        "n_trajectories": 4,
        "n_steps": 30,
        "steps_per_option": [30],
        "state_box": [[-1.2, 0.6], [-0.07, 0.07]],
    }
    title, rows = CONT.demos_summary(info)
    assert title == "demos import (minari)"
    labels = "from the data" if labelled else "none: one option (the CR-IRL case)"
    assert rows == [
        ("trajectories", 4),
        ("steps", 30),
        ("state dimension / actions", "2 / 3"),
        ("options", f"1 ({labels})"),
        ("steps per option", [30]),
        ("episode ends", "3 absorbed, 1 truncated (as the data say)"),
        ("expert", "Boltzmann, linear in 5^2 RBF features, fitted"),
        ("RBF grid", "5 per dimension: 5^2 = 25 centres and a constant, width 0.5 (scaled units)"),
        ("state box", "[-1.2, 0.6] x [-0.07, 0.07] (the dataset's observation space)"),
        ("expert fit", method_summary(METHOD)),
    ]
    del info["state_box"], info["expert"]["fit"]
    assert [r[0] for r in CONT.demos_summary(info)[1]][-2:] == ["expert", "RBF grid"]


def test_continuous_phase1_choices_hint_and_extend_options():
    assert CONT.phase1_choices(None, None, None) == (False, "rbf")
    assert CONT.phase1_choices(False, "rbf", None) == (False, "rbf")
    with pytest.raises(
        ValueError,
        match=exactly("--fit-expert: the expert of imported data was fitted by `demos import` already"),
    ):
        CONT.phase1_choices(True, None, None)
    with pytest.raises(ValueError, match=exactly("--policy-features tabular: continuous states use rbf")):
        CONT.phase1_choices(None, "tabular", None)
    assert CONT.no_feature_hint({"n_theta": 12345, "n_points": 2000}) == (
        "The policy class has 12,345 parameters for 2,000 points; try fewer RBF centres per dimension "
        "(demos import --rbf-per-dim), more demonstrations or a larger --rank-tol."
    )
    CONT.check_extend(fill="min", completion="none", support_radius=0.1, support_share=0.3)
    CONT.check_extend(fill="knn", completion="none", support_radius=None, support_share=None)
    for kwargs, message in (
        (dict(completion="optimal-value"), "--complete: optimal-value needs a known tabular model"),
        (dict(fill="zero"), "--fill zero does not apply to continuous: choose min, knn"),
        (dict(fill="knn", support_radius=0.1), "--support-radius is the support test of --fill min"),
    ):
        full = dict(fill="min", completion="none", support_radius=None, support_share=None) | kwargs
        with pytest.raises(ValueError, match=exactly(message)):
            CONT.check_extend(**full)


def test_continuous_phase1_hands_the_stored_recipe_to_the_k_nn_phase1(monkeypatch):
    """The features of the stored RBF recipe over the states scaled to the box (computed here by
    hand), the expert's stored parameters, and every option; the info names the policy class."""
    from stages.method.policies import LinearBoltzmann, LinearSigmoid, grid_rbf_features

    run = Recorder(({"points": 1}, {"shared": 2}, 26))
    monkeypatch.setattr(continuous, "phase1_samples", run)
    rng = np.random.default_rng(1)
    bounds = np.array([[-1.0, 3.0], [0.0, 0.5]])
    states = rng.uniform(bounds[:, 0], bounds[:, 1], size=(6, 2))
    steps = SimpleNamespace(state=states, action=np.array([0, 1, 2, 0, 1, 2], np.int32))
    arrays = {
        "state_bounds": bounds,
        "expert/theta": rng.normal(size=(2, 26, 3)),
        "expert/vartheta": rng.normal(size=(2, 26)),
        "expert/pi_omega": rng.random((6, 2)),
    }
    info = {
        "expert": {"rbf_per_dim": 5, "rbf_width": 0.5, "n_options": 2},
        "domain": {"gamma": 0.9, "n_actions": 3},
    }
    demos = Group(arrays=arrays, info=info)
    monkeypatch.setattr(continuous, "demos_from", lambda a: steps if a is arrays else None)
    out, out_info = CONT.phase1(
        demos, features="rbf", fit_expert=False, rank_tol=1e-4, knn=7, max_bytes=9, path="reduced"
    )
    assert out == {"points": 1}
    assert out_info == {
        "expert_source": "demos/expert",
        "policy": {
            "kind": "linear-boltzmann",
            "temperature": 1.0,
            "n_options": 2,
            "n_actions": 3,
            "n_features": 26,
        },
        "termination": {"kind": "linear-sigmoid", "n_features": 26},
        "shared": 2,
    }
    args, kwargs = run.args
    scaled = 2.0 * (states - bounds[:, 0]) / (bounds[:, 1] - bounds[:, 0]) - 1.0
    features = grid_rbf_features(scaled, 5, 0.5)
    assert args[0] is steps
    np.testing.assert_array_equal(args[1], steps.action)
    assert args[1].dtype == np.int64
    np.testing.assert_allclose(args[2], scaled, rtol=1e-14, atol=1e-15)
    policy, termination = args[3](), args[4]()
    assert isinstance(policy, LinearBoltzmann) and isinstance(termination, LinearSigmoid)
    probe = LinearBoltzmann(features, 2, 3, 1.0)
    theta = rng.normal(size=2 * 26 * 3)
    w, s = np.array([0, 1, 1]), np.array([0, 3, 5])
    np.testing.assert_allclose(policy.logits(theta, w, s), probe.logits(theta, w, s), rtol=1e-12)
    sig = LinearSigmoid(features, 2)
    vt = rng.normal(size=2 * 26)
    np.testing.assert_allclose(termination.logit(vt, w, s), sig.logit(vt, w, s), rtol=1e-12)
    np.testing.assert_array_equal(args[5], arrays["expert/theta"].ravel())
    np.testing.assert_array_equal(args[6], arrays["expert/vartheta"].ravel())
    assert args[7] is arrays["expert/pi_omega"] and len(args) == 8
    np.testing.assert_allclose(kwargs.pop("policy_features"), features, rtol=1e-12)
    assert kwargs == {
        "n_options": 2,
        "gamma": 0.9,
        "knn": 7,
        "basis": {"rank_tol": 1e-4, "path": "reduced", "max_bytes": 9},
    }


@pytest.mark.parametrize(
    "absorbed, relation", [([True, True, False], "seeks"), ([False, True, False], "avoids")]
)
def test_continuous_extend_places_the_kernel_values_against_the_absorbing_value(
    monkeypatch, absorbed, relation
):
    """The kernel model of every step, the state scale half the box, the action indices, the
    absorbing states the episodes ended in (none for an avoider), each point value and control
    placed against the absorbing value, and the termination's record."""
    rng = np.random.default_rng(2)
    values, negated = rng.normal(size=5), rng.normal(size=5)
    run = Recorder(
        ({"values": values, "controls/negated": negated, "support_states": 1}, {"controls": ["negated"]})
    )
    monkeypatch.setattr(continuous, "extend_kernel", run)
    bounds = np.array([[-1.0, 3.0], [0.0, 0.5]])
    finals = rng.normal(size=(3, 2))
    steps = SimpleNamespace(absorbed=np.array(absorbed), final_state=finals)
    demos = Group(arrays={"state_bounds": bounds}, info={"domain": {"n_actions": 3}})
    monkeypatch.setattr(continuous, "demos_from", lambda a: steps if a is demos.arrays else None)
    art = {"demos": demos, "select": Group(arrays={"reward": "R"})}
    options = dict(k=4, sigma_s=0.05, sigma_a=1e-3, fill="min", support_radius=0.2, support_share=0.3)
    arrays, info = CONT.extend(art, **options)
    np.testing.assert_allclose(arrays["values"], placed_point_values(values, relation), rtol=1e-15)
    np.testing.assert_allclose(arrays["controls/negated"], placed_point_values(negated, relation), rtol=1e-15)
    assert arrays["support_states"] == 1
    assert info == {
        "controls": ["negated"],
        "termination": {
            "relation": relation,
            "absorbed": sum(absorbed),
            "episodes": 3,
            "step_margin": STEP_MARGIN,
        },
    }
    args, kwargs = run.args
    assert args == (steps, "R")
    for key, expected in (
        ("state_scale", [2.0, 0.25]),
        ("actions", [0.0, 1.0, 2.0]),
        ("state_bounds", bounds),
        ("terminal_states", finals[np.array(absorbed)] if relation == "seeks" else np.zeros((0, 2))),
    ):
        np.testing.assert_array_equal(kwargs.pop(key), expected, strict=key != "actions")
    assert kwargs == options | {"action_scale": 1.0}


def test_continuous_reward_models_figures_and_evaluation(monkeypatch):
    models = Recorder({"ocr-irl": "R", "negated": "N"})
    monkeypatch.setattr(continuous, "kernel_reward_models", models)
    g = Group(
        arrays={"support_states": "S", "support_actions": "A"},
        info={"actions": [0, 1], "state_bounds": [[0, 1], [2, 3]]},
    )
    assert CONT.reward_models(g) == {"ocr-irl": "R", "negated": "N"}
    assert models.args == ((g.arrays, g.info), {"actions": [0, 1], "bounds": [[0, 1], [2, 3]]})
    grid = Recorder(("x", "y", "v"))
    monkeypatch.setattr(continuous, "reward_on_grid", grid)
    figure = CONT.reward_figure({"extend": g})
    (model,), kwargs = grid.args
    assert model == "R"
    np.testing.assert_array_equal(kwargs.pop("bounds"), [[0, 1], [2, 3]])
    np.testing.assert_array_equal(kwargs.pop("actions"), [0, 1])
    assert kwargs == {}
    assert figure == Figure(
        "car_reward",
        {
            "grid_p": "x",
            "grid_v": "y",
            "values": "v",
            "actions": figure.data["actions"],
            "demos": ("S", "A"),
            "axis_labels": ("state[0]", "state[1]"),
        },
    )
    np.testing.assert_array_equal(figure.data["actions"], [0, 1])
    for d in (2,):
        CONT.check_reward_figure({"demos": Group(info={"domain": {"state_dim": d}})})
    with pytest.raises(
        UserError,
        match=exactly("--plot draws the reward over a plane of 2-d states; these have 3 dimensions"),
    ):
        CONT.check_reward_figure({"demos": Group(info={"domain": {"state_dim": 3}})})
    ev = Group(
        arrays={"mean": 1, "std": 2},
        info={"labels": ["env reward"]},
        params={"runs": 3, "env": "CartPole-v1"},
    )
    assert CONT.evaluation_figure({"evaluate": ev}, EvaluateOptions()) == Figure(
        "learning_curves",
        {
            "mean": 1,
            "std": 2,
            "labels": ["env reward"],
            "runs": 3,
            "title": "CartPole-v1: FQI, 3 runs",
            "ylabel": "greedy policy's return under the environment's reward",
            "xlabel": "FQI iteration",
        },
    )


def test_continuous_evaluation_parameters_and_what_fqi_is_handed(monkeypatch):
    with pytest.raises(UserError, match=r"\(box observations, discrete actions\)"):
        CONT.evaluate_params(EvaluateOptions())
    options = EvaluateOptions(
        env="CartPole-v1", iterations=3, samples=50, rollouts=2, max_steps=40, jobs=2, fqi="refit"
    )
    expected = {
        "env": "CartPole-v1",
        "iterations": 3,
        "samples": 50,
        "rollouts": 2,
        "max_steps": 40,
        "n_jobs": 2,
        "fqi": "refit",
        "learner": "default",
        "steps": None,  # DQN's steps: only with --learner dqn
    }
    assert CONT.evaluate_params(options) == expected | {"runs": 3}
    dqn = EvaluateOptions(**{**options.__dict__, "learner": "dqn", "steps": 700})
    assert CONT.evaluate_params(dqn) == expected | {"runs": 3, "learner": "dqn", "steps": 700}
    assert CONT.evaluate_params(EvaluateOptions(**{**options.__dict__, "runs": 5})) == expected | {"runs": 5}
    check = Recorder()
    monkeypatch.setattr(continuous, "check_box_env", check)
    CONT.check_evaluation({"demos": Group(info={"domain": {"state_dim": 4, "n_actions": 2}})}, options)
    assert check.args == (("CartPole-v1", 4, 2), {})
    run = Recorder(("arrays", "info"))
    monkeypatch.setattr(continuous, "env_fqi_evaluation", run)
    monkeypatch.setattr(continuous, "demos_from", lambda arrays: ("steps", arrays))
    monkeypatch.setattr(
        continuous.ContinuousDomain, "reward_models", lambda self, g: {"ocr-irl": 1, "negated": 2}
    )
    demos = Group(
        arrays={"reward": np.ones(3)}, info={"domain": {"gamma": 0.95}, "source": {"rewards": True}}
    )
    progress = Recorder()
    assert CONT.evaluate({"demos": demos, "extend": "E"}, options, seed=4, progress=progress) == (
        "arrays",
        "info",
    )
    args, kwargs = run.args
    assert args == ("CartPole-v1", ("steps", demos.arrays), {"ocr-irl": 1, "control: negated": 2})
    assert kwargs == {
        "gamma": 0.95,
        "runs": 3,
        "iterations": 3,
        "samples": 50,
        "rollouts": 2,
        "max_steps": 40,
        "n_jobs": 2,
        "fqi": "refit",
        "seed": 4,
        "progress": progress,
        "has_rewards": True,
    }


def test_check_box_env_names_what_does_not_fit():
    from stages.domains.imported.continuous_env import check_box_env

    check_box_env("MountainCar-v0", 2, 3)
    with pytest.raises(
        UserError,
        match=exactly(
            "--env MountainCar-v0 observes Box([-1.2  -0.07], [0.6  0.07], (2,), float32), "
            "the demonstrations 3-d states"
        ),
    ):
        check_box_env("MountainCar-v0", 3, 3)
    with pytest.raises(
        UserError,
        match=exactly("--env MountainCar-v0 acts in Discrete(3), the demonstrations with 2 actions"),
    ):
        check_box_env("MountainCar-v0", 2, 2)
    with pytest.raises(
        UserError, match=r"^--env FrozenLake-v1 observes Discrete\(16\), the demonstrations 2-d states$"
    ):
        check_box_env("FrozenLake-v1", 2, 4)


# --- tabular_env -----------------------------------------------------------------------------

NO_TABLE = "OcrirlTestNoTable-v0"  # discrete spaces, no transition table `P`


def one_step_env(n_states: int, n_actions: int, table: dict | None = None):
    """A discrete environment whose every episode ends after one step at state 0, with the
    transition table `table` as its `P` (none when None) and no initial state distribution."""
    import gymnasium as gym

    class OneStep(gym.Env):
        observation_space, action_space = gym.spaces.Discrete(n_states), gym.spaces.Discrete(n_actions)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return 0, {}

        def step(self, action):
            return 0, 0.0, True, False, {}

    env = OneStep()
    if table is not None:
        env.P = table
    return env


def no_table_env():
    return one_step_env(3, 2)


def setup_module():
    import gymnasium as gym

    if NO_TABLE not in gym.registry:
        gym.register(id=NO_TABLE, entry_point=no_table_env)
    if NO_STARTS not in gym.registry:
        gym.register(id=NO_STARTS, entry_point=lake_without_starts)


def test_env_table_is_the_toy_text_model_or_none():
    import gymnasium as gym

    from stages.domains.imported.tabular_env import env_table

    model, S, A, isd = env_table("FrozenLake-v1")
    assert (S, A) == (16, 4) and type(S) is int and type(A) is int
    lake = gym.make("FrozenLake-v1").unwrapped
    assert model == lake.P
    np.testing.assert_array_equal(isd, lake.initial_state_distrib)  # the lake starts at 0 only
    assert np.flatnonzero(isd).tolist() == [0]
    assert env_table(NO_TABLE) is None
    assert env_table(NO_STARTS)[3] is None  # a table without an initial state distribution


def test_point_scores_against_counting():
    """R and -R from /select, each point's demonstrated count and its share of its (option,
    state)'s steps by counting, and the fitted expert's log-probability by its mixture."""
    from collections import Counter

    from stages.domains.imported.tabular_env import point_scores
    from tests.stages.domains.test_imported_tabular import expert_log_pi, tabular_art

    art = tabular_art([True, False, True, True])
    d, p1 = art["demos"], art["phase1"]
    steps = list(zip(d["option"].tolist(), d["state"].tolist(), d["action"].tolist(), strict=True))
    count, at = Counter(steps), Counter((w, s) for w, s, _ in steps)
    points = list(
        zip(
            p1["points/option"].tolist(),
            p1["points/state"].tolist(),
            p1["points/action"].tolist(),
            strict=True,
        )
    )
    scores, s, a = point_scores(art)
    R = art["select"]["reward"]
    assert list(scores) == ["R", "-R", "count", "share", "log pi-hat"]
    np.testing.assert_array_equal(scores["R"], R)
    np.testing.assert_array_equal(scores["-R"], -R)
    np.testing.assert_array_equal(scores["count"], np.array([count[p] for p in points], float), strict=True)
    np.testing.assert_allclose(scores["share"], [count[p] / at[p[:2]] for p in points], rtol=1e-15)
    log_pi = expert_log_pi(art)
    np.testing.assert_allclose(scores["log pi-hat"], [log_pi[p[1], p[2]] for p in points], rtol=1e-12)
    np.testing.assert_array_equal(s, [p[1] for p in points])
    np.testing.assert_array_equal(a, [p[2] for p in points])


def cliff_demos(has_rewards: bool):
    from stages.learners.rollouts import Demonstrations

    state, action = np.array([36, 24, 25, 26, 36, 24, 24]), np.array([0, 1, 1, 2, 0, 1, 3])
    return Demonstrations(
        offsets=np.array([0, 4, 7]),
        option=np.zeros(7, np.int64),
        state=state,
        action=action,
        termination=np.array([True, False, False, False, True, False, False]),
        reward=np.array([-1.0, -1.0, -1.0, -100.0, -1.0, -1.0, -1.0]) if has_rewards else np.zeros(7),
        final_state=np.array([36, 25]),
        absorbed=np.array([False, False]),
    )


@pytest.mark.parametrize("has_rewards", [True, False])
def test_tabular_references_roll_out_a_random_policy_and_bc_from_the_same_seeds(has_rewards):
    """On CliffWalking (deterministic): BC, the most frequent demonstrated action at the
    demonstrated states and the fitted expert's most probable one elsewhere, stepped here episode
    by episode from each reset seed; the random policy from the same seeds; the demonstrator's
    mean return from the recorded rewards."""
    import gymnasium as gym

    from stages.domains.envs import policy_episodes
    from stages.domains.imported.tabular_env import tabular_references

    demos = cliff_demos(has_rewards)
    probs = np.random.default_rng(3).dirichlet(np.ones(4), size=48)
    got = tabular_references(
        "CliffWalking-v1",
        demos,
        probs,
        episodes=5,
        max_steps=30,
        has_rewards=has_rewards,
        rng=np.random.default_rng(9),
    )
    bc = probs.argmax(axis=1)
    bc[[36, 25, 26]] = [0, 1, 2]
    bc[24] = 1  # twice 1, once 3
    rng = np.random.default_rng(9)
    seeds = [int(x) for x in rng.integers(2**31 - 1, size=5)]
    env = gym.make("CliffWalking-v1")
    returns, ended = [], []
    for seed in seeds:
        s, _ = env.reset(seed=seed)
        total, done = 0.0, False
        for _ in range(30):
            s, r, done, truncated, _ = env.step(int(bc[s]))
            total += r
            if done or truncated:
                break
        returns.append(total), ended.append(done)
    random_ret, random_end = policy_episodes(
        lambda: gym.make("CliffWalking-v1"),
        lambda x, idx: rng.integers(4, size=len(idx)),
        seeds,
        30,
        dtype=np.int64,
    )
    assert got == {
        "demonstrator": {
            "mean_return": -53.0 if has_rewards else None,  # (-103 - 3) / 2
            "episodes": 2,
            "terminated_share": 0.0,
            "from": "the demonstrations' rewards" if has_rewards else "none: the import held no rewards",
        },
        "random": {
            "mean_return": float(np.mean(random_ret)),
            "episodes": 5,
            "terminated_share": float(np.mean(random_end)),
            "policy": "uniformly random actions",
        },
        "bc": {
            "mean_return": float(np.mean(returns)),
            "episodes": 5,
            "terminated_share": float(np.mean(ended)),
            "policy": "greedy: the most frequent demonstrated action, the fitted expert's elsewhere",
        },
    }


def test_env_diagnostics_on_frozenlake_and_none_without_a_table():
    """The values against the lake's optimal advantage (`values_information` on the points'
    scores) and, per reward, the reached and trapped states over every state and over the start
    state, from the lake's own table; {} for an environment without one."""
    import gymnasium as gym

    from stages.common.tables import optimal_advantage, trapped_states
    from stages.common.values import values_information
    from stages.domains.imported.tabular_env import env_diagnostics, point_scores
    from stages.method.support import terminal_values
    from tests.stages.domains.test_imported_tabular import tabular_art

    art = tabular_art([True, True, False, True], n_states=16, n_actions=4, seed=5)
    rng = np.random.default_rng(6)
    rewards = [("ocr-irl", rng.normal(size=(16, 4))), ("control: support", -np.ones((16, 4)))]
    ends = np.zeros(16, bool)
    ends[15] = True  # the goal demonstrated, no hole
    got = env_diagnostics("FrozenLake-v1", art, rewards, gamma=0.95, ends=ends)
    model = gym.make("FrozenLake-v1").unwrapped.P
    scores, s, a = point_scores(art)
    expected = values_information(
        scores, optimal_advantage(model, 16, 4, 0.95)[s, a], s, added_to=("count", "share", "log pi-hat")
    )
    assert got["values_information"] == expected
    for label, table in rewards:
        reached, trapped = trapped_states(model, table, 0.95, terminal=terminal_values(ends, 0.95))
        assert got["traps"][label] == {
            "reached": int(reached.sum()),
            "trapped": int(trapped.sum()),
            "start_states": int(reached[0]),
            "trapped_starts": int(trapped[0]),
        }
    assert list(got) == ["values_information", "traps"] and list(got["traps"]) == [
        "ocr-irl",
        "control: support",
    ]
    assert got["traps"]["control: support"]["trapped"] > 0  # a constant reward does not lead to the goal
    assert env_diagnostics(NO_TABLE, art, rewards, gamma=0.95) == {}


# --- the /demos groups of imports, and the evaluations' bookkeeping ----------------------------


def two_option_demos():
    from stages.learners.rollouts import Demonstrations

    option = np.array([0, 0, 1, 1, 0, 1, 1, 1])
    return Demonstrations(
        offsets=np.array([0, 4, 8]),
        option=option,
        state=np.array([0, 1, 2, 1, 0, 2, 2, 1]),
        action=np.array([1, 0, 2, 2, 1, 0, 2, 1]),
        termination=np.array([True, False, True, False, True, True, False, False]),
        reward=np.zeros(8),
        final_state=np.array([2, 0]),
        absorbed=np.array([True, False]),
    )


@pytest.mark.parametrize("with_features", [True, False])
def test_imported_tabular_demos_record_the_expert_and_the_steps(with_features):
    features = np.array([[1, 0], [1, 1], [0, 1], [2, 2]]) if with_features else None
    demos = two_option_demos()
    source = {"format": "npz", "option_labels": True}
    arrays, info = tabular.imported_tabular_demos(
        demos, n_states=4, n_actions=3, gamma=0.9, l2=0.01, source=source, state_features=features
    )
    assert info == {
        "domain": {"name": "tabular", "gamma": 0.9, "n_states": 4, "n_actions": 3},
        "expert": {
            "policy": "tabular-boltzmann",
            "temperature": 1.0,
            "termination": "tabular-sigmoid",
            "policy_over_options": "boltzmann-over-q-omega",
            "temperature_omega": 1.0,
            "n_options": 2,
            "fitted": {"l2": 0.01, "features": "given" if with_features else "tabular"},
            "fit": METHOD,
        },
        "terminations_recorded": True,
        "noise": 0.0,
        "source": source,
        "n_trajectories": 2,
        "n_steps": 8,
        "mean_length": 4.0,
        "absorbed": 1,
        "steps_per_option": [3, 5],
    }
    assert arrays["expert/theta"].shape == (2, 4, 3) and arrays["expert/q_omega"].shape == (4, 2)
    assert arrays["expert/vartheta"].shape == (2, 4)
    if with_features:
        np.testing.assert_array_equal(arrays["state_features"], features.astype(float), strict=True)
        # the fit is linear in the features: state 3's features are twice state 1's, so are its logits
        np.testing.assert_allclose(arrays["expert/theta"][:, 3], 2 * arrays["expert/theta"][:, 1], rtol=1e-10)
    else:
        assert "state_features" not in arrays
    info_none = tabular.imported_tabular_demos(
        demos, n_states=4, n_actions=3, gamma=0.9, l2=0.01, source={"format": "npz"}
    )[1]
    assert info_none["terminations_recorded"] is False
    one = tabular.imported_tabular_demos(
        demos.__class__(**{**demos.as_arrays(), "option": np.zeros(8, np.int64)}),
        n_states=4,
        n_actions=3,
        gamma=0.9,
        l2=0.01,
        source=source,
    )[1]
    assert one["steps_per_option"] == [8] and one["expert"]["n_options"] == 1


def test_imported_continuous_demos_record_the_rbf_expert(monkeypatch):
    """The info of a continuous import, the fits' record, the policy over options fitted at
    temperature 1 (its stored parameters give the stored probabilities, whose mean over the choices
    is the choices' frequency), and the refusal of too large a grid: at its limit, and one past it."""
    from stages.learners.rollouts import Demonstrations

    rng = np.random.default_rng(3)
    T = 40
    option = np.repeat(rng.integers(0, 2, 10), 4)
    demos = Demonstrations(
        offsets=np.array([0, 20, 40]),
        option=option,
        state=rng.uniform(-1, 1, (T, 2)),
        action=rng.integers(0, 2, T),
        termination=np.isin(np.arange(T), np.arange(0, T, 4)),
        reward=np.zeros(T),
        final_state=np.zeros((2, 2)),
        absorbed=np.array([False, True]),
    )
    bounds = np.array([[-1, 1], [-1, 1]])  # integers: stored as floats
    source = {"format": "npz", "option_labels": False}
    kwargs = dict(
        n_actions=2, bounds=bounds, gamma=0.95, l2=1e-6, rbf_per_dim=2, rbf_width=0.5, source=source
    )
    arrays, info = continuous.imported_continuous_demos(demos, **kwargs)
    fit = info["expert"].pop("fit")
    assert fit.keys() == METHOD.keys() | {"fits"}
    assert list(fit["fits"]) == ["policy", "termination", "policy_over_options"]
    assert info == {
        "domain": {"name": "continuous", "gamma": 0.95, "state_dim": 2, "n_actions": 2, "actions": [0, 1]},
        "expert": {
            "policy": "linear-boltzmann",
            "termination": "linear-sigmoid",
            "policy_over_options": "linear-boltzmann",
            "temperature": 1.0,
            "rbf_per_dim": 2,
            "rbf_width": 0.5,
            "l2": 1e-6,
            "n_options": 2,
        },
        "terminations_recorded": False,
        "noise": 0.0,
        "source": source,
        "n_trajectories": 2,
        "n_steps": 40,
        "mean_length": 20.0,
        "absorbed": 1,
        "steps_per_option": np.bincount(option, minlength=2).tolist(),
        "state_box": [[-1.0, 1.0], [-1.0, 1.0]],
    }
    np.testing.assert_array_equal(arrays["state_bounds"], bounds.astype(float), strict=True)
    features = continuous.state_features(demos.state, bounds.astype(float), 2, 0.5)
    logits = features @ arrays["expert/omega"]
    p = np.exp(logits - logits.max(axis=1, keepdims=True))
    np.testing.assert_allclose(arrays["expert/pi_omega"], p / p.sum(axis=1, keepdims=True), rtol=1e-10)
    # maximum likelihood with a constant feature: the fitted probabilities at the steps where an option
    # was chosen sum to the counts of the choices (at temperature 1, the temperature they are stored at)
    chosen = demos.termination
    np.testing.assert_allclose(
        arrays["expert/pi_omega"][chosen].mean(axis=0),
        np.bincount(option[chosen], minlength=2) / chosen.sum(),
        atol=1e-4,
    )
    assert all(type(x) is float for row in info["state_box"] for x in row)  # floats, as /demos/state_bounds
    labelled = {"format": "npz", "option_labels": True}
    assert continuous.imported_continuous_demos(demos, **(kwargs | {"source": labelled}))[1][
        "terminations_recorded"
    ]
    monkeypatch.setattr(continuous, "MAX_FEATURES", 9)
    continuous.imported_continuous_demos(demos, **(kwargs | {"rbf_per_dim": 3}))  # 3^2 = 9: at the limit
    with pytest.raises(
        UserError,
        match=exactly(
            "--rbf-per-dim 4 gives 16 RBF centres in 2 dimensions (at most 9): "
            "choose fewer centres per dimension"
        ),
    ):
        continuous.imported_continuous_demos(demos, **(kwargs | {"rbf_per_dim": 4}))


def test_env_evaluation_hands_each_table_to_sarsa_and_summarises_its_returns(monkeypatch):
    """The tables rescaled onto [-1, 0] (or handed on as placed), each condition with its own
    seed stream, and the arrays and info from the returns SARSA gives (a recorder here)."""
    import stages.domains.envs as envs
    from stages.common.report import last_tenth
    from stages.domains.base import contrasts_with_env
    from stages.domains.imported.tabular_env import env_evaluation
    from stages.learners.sarsa import SarsaConfig
    from stages.method.support import terminal_values

    rng = np.random.default_rng(4)
    tables = [
        ("ocr-irl", rng.normal(size=(16, 4))),
        ("control: support", np.where(rng.random((16, 4)) < 0.5, 0.0, -1.0)),
    ]
    returns = [rng.normal(size=(3, 20)) for _ in range(3)]
    ends = [rng.random((3, 20)) < 0.5 for _ in range(3)]
    sarsa = Recorder((returns, ends, "the table"))
    monkeypatch.setattr(envs, "sarsa_episodes_with_rewards", sarsa)
    config = SarsaConfig(runs=3, episodes=20)
    progress = Recorder()
    demonstrated = rng.random(16) < 0.3
    for rescale, paying in ((True, {}), (False, {"control: support": demonstrated})):
        sarsa.calls.clear()
        arrays, info = env_evaluation(
            "FrozenLake-v1", tables, config, seed=8, progress=progress, rescale=rescale, ends=paying
        )
        (env_id, handed, cfg, streams), kwargs = sarsa.args
        terminal = kwargs.pop("terminal")
        assert (env_id, cfg, kwargs) == ("FrozenLake-v1", config, {"progress": progress})
        assert terminal[:2] == [None, None] and len(terminal) == 3  # the env's reward, and ocr-irl
        if paying:  # only the labelled table pays, at the learner's gamma
            np.testing.assert_array_equal(terminal[2], terminal_values(demonstrated, config.gamma))
        else:
            assert terminal[2] is None
        assert handed[0] is None and len(handed) == 3
        for (label, table), got in zip(tables, handed[1:], strict=True):
            lo, hi = table.min(), table.max()
            np.testing.assert_allclose(
                got, (table - lo) / (hi - lo) - 1.0 if rescale else table, rtol=1e-14, atol=1e-15
            )
            assert info["rescale"][label] == (
                {"from_min": lo, "from_max": hi, "to_min": -1.0, "to_max": 0.0}
                if rescale
                else {"from_min": lo, "from_max": hi, "to_min": lo, "to_max": hi, "as_extended": True}
            )
        assert [s.entropy for s in streams] == [8] * 3 and [s.spawn_key for s in streams] == [
            (0,),
            (1,),
            (2,),
        ]
        ret = np.stack(returns)
        assert arrays.keys() == {"returns", "mean", "std", "terminated"}
        np.testing.assert_array_equal(arrays["returns"], ret)
        np.testing.assert_allclose(arrays["mean"], ret.mean(axis=1), rtol=1e-15)
        np.testing.assert_allclose(arrays["std"], ret.std(axis=1), rtol=1e-15)
        np.testing.assert_array_equal(arrays["terminated"], np.stack(ends))
        labels = ["env reward", "ocr-irl", "control: support"]
        tail = last_tenth(20)
        assert info == {
            "labels": labels,
            "env": "FrozenLake-v1",
            "dynamics": "the table",
            "rescale": info["rescale"],
            "undemonstrated_end": {
                "value": -0.9 * 0.01 / (1 - config.gamma),
                "labels": list(paying),
            },
            "final_mean_return": {lab: float(ret[i, :, -tail:].mean()) for i, lab in enumerate(labels)},
            "area_under_curve": {lab: float(ret[i].mean()) for i, lab in enumerate(labels)},
            "contrasts": contrasts_with_env(ret, labels),
        }


def test_the_environment_checks_and_the_model_say_what_does_not_fit():
    from stages.domains.imported.tabular_env import check_env, env_epic, env_model, finite_or_none

    P, terminal = env_model("FrozenLake-v1", 16, 4)
    assert terminal.dtype == bool and P.shape == (16, 4, 16)
    with pytest.raises(
        UserError,
        match=exactly("--env FrozenLake-v1 has 16 states and 4 actions, the demonstrations 15 and 4"),
    ):
        check_env("FrozenLake-v1", 15, 4)
    with pytest.raises(UserError, match=r"^--env MountainCar-v0: .+"):
        check_env("MountainCar-v0", 2, 3)
    with pytest.raises(
        UserError,
        match=exactly(
            f"--env {NO_TABLE}: not a toy-text environment with a transition table (FrozenLake, "
            "CliffWalking, Taxi); --complete optimal-value needs the model"
        ),
    ):
        env_model(NO_TABLE, 3, 2)
    assert env_epic(NO_TABLE, [("ocr-irl", np.zeros((3, 2)))], cliff_demos(False), gamma=0.9) is None
    assert finite_or_none(float("nan")) is None and finite_or_none(np.float64(0.25)) == 0.25


def test_demonstrated_transitions_have_the_documented_types():
    from stages.domains.imported.continuous_env import demonstrated_transitions
    from stages.learners.rollouts import Demonstrations

    demos = Demonstrations(
        offsets=np.array([0, 2, 3]),
        option=np.zeros(3, np.int64),
        state=np.array([[0, 1], [2, 3], [4, 5]]),  # integers: floats out
        action=np.array([1, 0, 1], np.int32),
        termination=np.array([True, False, True]),
        reward=np.array([1, 2, 3]),
        final_state=np.array([[6, 7], [8, 9]]),
        absorbed=np.array([0, 1]),
    )
    s, a, r, s2, done = demonstrated_transitions(demos)
    np.testing.assert_array_equal(s, demos.state.astype(float), strict=True)
    np.testing.assert_array_equal(a, demos.action.astype(np.int64), strict=True)
    np.testing.assert_array_equal(r, [1.0, 2.0, 3.0], strict=False)
    assert r.dtype == float
    np.testing.assert_array_equal(s2, np.array([[2.0, 3.0], [6.0, 7.0], [8.0, 9.0]]), strict=True)
    np.testing.assert_array_equal(done, np.array([False, False, True]), strict=True)


def test_continuous_references_seed_bc_from_their_generator(monkeypatch):
    import gymnasium as gym

    import stages.domains.envs as envs
    import stages.learners.bc as bc
    from stages.domains.imported.continuous_env import continuous_references

    seen = {}

    class FakeBC:
        def __init__(self, states, actions, *, seed):
            seen["seed"] = seed

        def act(self, x):
            return np.zeros(len(x), np.int64)

    monkeypatch.setattr(bc, "ClassifierPolicy", FakeBC)
    monkeypatch.setattr(
        envs,
        "policy_episodes",
        lambda make, act, seeds, steps: (np.array([1.0, 3.0]), np.array([True, False])),
    )
    demos = SimpleNamespace(
        state=np.zeros((2, 4)), action=np.zeros(2, np.int64), reward=np.zeros(2), offsets=np.array([0, 2])
    )
    demos.n_trajectories, demos.absorbed = 1, np.array([True])
    got = continuous_references(
        lambda: gym.make("CartPole-v1"),
        demos,
        seeds=[1, 2],
        max_steps=5,
        has_rewards=False,
        rng=np.random.default_rng(6),
    )
    assert seen["seed"] == int(np.random.default_rng(6).integers(2**31 - 1))
    assert got["random"] == {
        "mean_return": 2.0,
        "episodes": 2,
        "terminated_share": 0.5,
        "policy": "uniformly random actions",
    }
    assert (
        got["bc"]["policy"]
        == f"greedy: an extra-trees classifier ({bc.BC_TREES} trees) of the demonstrated (s, a)"
    )


def test_continuous_check_evaluation_asks_for_stable_baselines3_only_for_dqn(monkeypatch):
    import stages.learners.dqn as dqn

    def missing():
        raise ImportError("--learner dqn needs stable-baselines3 (a stand-in)")

    monkeypatch.setattr(dqn, "require_sb3", missing)
    monkeypatch.setattr(continuous, "check_box_env", Recorder())
    art = {"demos": Group(info={"domain": {"state_dim": 4, "n_actions": 2}})}
    options = EvaluateOptions(env="CartPole-v1")
    CONT.check_evaluation(art, options)  # the default learner needs no stable-baselines3
    dqn_options = EvaluateOptions(env="CartPole-v1", learner="dqn", steps=100)
    with pytest.raises(UserError, match=exactly("--learner dqn needs stable-baselines3 (a stand-in)")):
        CONT.check_evaluation(art, dqn_options)


def test_continuous_evaluate_trains_on_the_extension_it_is_given_and_names_the_rbf_choice(monkeypatch):
    run = Recorder(("arrays", "info"))
    monkeypatch.setattr(continuous, "env_fqi_evaluation", run)
    monkeypatch.setattr(continuous, "demos_from", lambda arrays: "steps")
    monkeypatch.setattr(continuous.ContinuousDomain, "reward_models", lambda self, g: {"ocr-irl": g})
    demos = Group(arrays={}, info={"domain": {"gamma": 0.9}, "source": {"rewards": False}})
    options = EvaluateOptions(env="CartPole-v1", iterations=1)
    CONT.evaluate({"demos": demos, "extend": "the extension"}, options, seed=0, progress=Recorder())
    assert run.args[0] == ("CartPole-v1", "steps", {"ocr-irl": "the extension"})
    info = {
        "domain": {"state_dim": 2, "n_actions": 3},
        "source": {"format": "npz", "episode_ends": ENDS, "rbf_grid": "--rbf-per-dim"},
        "expert": {"n_options": 1, "rbf_per_dim": 4, "rbf_width": 0.5},
        "n_trajectories": 4,
        "n_steps": 30,
        "steps_per_option": [30],
    }
    rows = dict(CONT.demos_summary(info)[1])
    assert rows["RBF grid"] == (
        "4 per dimension: 4^2 = 16 centres and a constant, width 0.5 (scaled units), as --rbf-per-dim says"
    )


def test_check_box_env_refuses_continuous_actions():
    from stages.domains.imported.continuous_env import check_box_env

    with pytest.raises(
        UserError,
        match=exactly(
            "--env Pendulum-v1 acts in Box(-2.0, 2.0, (1,), float32), the demonstrations with 1 actions"
        ),
    ):
        check_box_env("Pendulum-v1", 3, 1)


def test_continuous_check_extend_passes_the_support_share_on():
    with pytest.raises(ValueError, match=exactly("--support-share is the support test of --fill min")):
        CONT.check_extend(fill="knn", completion="none", support_radius=None, support_share=0.5)


def test_coverage_info_with_every_state_or_none_demonstrated():
    """The median distance of the undemonstrated states: none when every state is demonstrated,
    inf when none is (no demonstrated state to be near), the median of a hand count otherwise."""
    features = np.array([[0.0], [1.0], [3.0], [7.0]])
    assert tabular.coverage_info(features, np.ones(4, bool)) == {
        "demonstrated_states": 4,
        "states": 4,
        "median_distance_undemonstrated": None,
    }
    assert tabular.coverage_info(features, np.zeros(4, bool))["median_distance_undemonstrated"] == np.inf
    some = tabular.coverage_info(features, np.array([True, False, False, True]))
    assert some["median_distance_undemonstrated"] == (1.0 + 3.0) / 2  # 1 from 0, 3 from 0 (4 from 7)
    assert tabular.coverage_info(None, np.array([True, False]))["median_distance_undemonstrated"] is None


def test_trained_as_placed_reads_the_training_record_before_the_termination_record():
    assert tabular.trained_as_placed({"training": tabular.AS_PLACED})
    assert not tabular.trained_as_placed({"training": "rescaled", "termination": {"relation": "seeks"}})
    assert tabular.trained_as_placed({"termination": {"relation": "seeks"}})  # a file of 0.2.0
    assert not tabular.trained_as_placed({})


NO_STARTS = "OcrirlTestLakeWithoutStarts-v0"  # FrozenLake's table P, no initial_state_distrib


def lake_without_starts():
    import gymnasium as gym

    return one_step_env(16, 4, gym.make("FrozenLake-v1").unwrapped.P)


def test_env_diagnostics_without_start_states_counts_none():
    """A table but no initial state distribution: the traps over every state as the lake's own,
    none over the start states (there are none to count)."""
    import gymnasium as gym

    from stages.common.tables import trapped_states
    from stages.domains.imported.tabular_env import env_diagnostics
    from tests.stages.domains.test_imported_tabular import tabular_art

    art = tabular_art([True, True, False, True], n_states=16, n_actions=4, seed=5)
    table = np.random.default_rng(7).normal(size=(16, 4))
    got = env_diagnostics(NO_STARTS, art, [("ocr-irl", table)], gamma=0.95)
    reached, trapped = trapped_states(gym.make("FrozenLake-v1").unwrapped.P, table, 0.95)
    assert got["traps"]["ocr-irl"] == {
        "reached": int(reached.sum()),
        "trapped": int(trapped.sum()),
        "start_states": 0,
        "trapped_starts": 0,
    }


def test_tabular_extend_defaults_to_no_completion_share_or_environment(monkeypatch):
    run = Recorder(("arrays", "info"))
    monkeypatch.setattr(tabular, "extend_imported_tabular", run)
    assert TAB.extend("art", fill="min") == ("arrays", "info")
    assert run.args == (("art",), {"fill": "min", "share": None, "completion": "none", "env_id": None})
