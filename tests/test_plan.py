"""Planning a sweep and the convergence criterion."""

from __future__ import annotations

import pytest

from dio_bench import DioError, ScenarioError
from dio_bench.harness.plan import PAPER_ALPHAS, plan
from dio_bench.harness.trial import Convergence


def test_a_scenario_expands_to_alphas_times_seeds():
    specs = plan("gridworld-intermediate", budget="nightly")
    assert len(specs) == len(PAPER_ALPHAS) * 2
    assert {s.alpha for s in specs} == set(PAPER_ALPHAS) and {s.seed for s in specs} == {0, 1}
    assert len({s.trial_id for s in specs}) == len(specs)
    assert [s.trial_id for s in specs] == [s.trial_id for s in plan("gridworld-intermediate")]


def test_overrides():
    specs = plan("gridworld-dense", alphas=[0, 1], seeds=3, budget="smoke", frames=4096,
                 deploy_episodes=7)
    assert len(specs) == 6 and {s.frames for s in specs} == {4096}
    assert {s.deploy_episodes for s in specs} == {7} and {s.budget for s in specs} == {"smoke"}


def test_family_with_densities_reuses_registered_scenarios():
    specs = plan("gridworld", alphas=[0], seeds=1, densities=[0.05, 0.1, 0.15])
    assert [s.scenario for s in specs] == ["gridworld-minimal", "gridworld-intermediate",
                                           "gridworld-minimal"]
    assert [s.params["density"] for s in specs] == [0.05, 0.1, 0.15]
    # the same setting reached two ways is one trial
    assert specs[1].trial_id == plan("gridworld-intermediate", alphas=[0], seeds=1)[0].trial_id


def test_family_without_densities_is_every_registered_scenario():
    names = {s.scenario for s in plan("gridworld", alphas=[0], seeds=1, budget="smoke")}
    assert {"gridworld-minimal", "gridworld-large", "gridworld-paper"} <= names


def test_the_rule_pack_hash_is_part_of_the_identity(tmp_path):
    from dio_bench.scenarios import rule_pack

    copy = tmp_path / "copy.pl"
    copy.write_text(rule_pack("dynamic_obstacles.pl").read_text())
    edited = tmp_path / "edited.pl"
    edited.write_text(copy.read_text() + "\n% edited\n")
    base = plan("gridworld-intermediate", alphas=[1], seeds=1)[0].trial_id
    assert plan("gridworld-intermediate", alphas=[1], seeds=1, rules=copy)[0].trial_id == base
    assert plan("gridworld-intermediate", alphas=[1], seeds=1, rules=edited)[0].trial_id != base


@pytest.mark.parametrize("kwargs, error", [
    ({"alphas": [-0.5]}, DioError), ({"budget": "huge"}, DioError), ({"seeds": 0}, DioError),
    ({"densities": [1.2]}, DioError),
])
def test_bad_plans(kwargs, error):
    with pytest.raises(error):
        plan("gridworld-intermediate", **kwargs)


def test_unknown_name_suggests():
    with pytest.raises(ScenarioError, match="did you mean gridworld-dense"):
        plan("gridworld-dens")


def test_convergence_criterion():
    c = Convergence(min_frames=1000, window=10, epsilon=0.05, patience=3)
    assert not c.reached(500, 50, [0.5, 0.5, 0.5])          # too early
    assert not c.reached(2000, 5, [0.5, 0.5, 0.5])          # too few episodes
    assert not c.reached(2000, 50, [0.5, 0.5])              # not enough checkpoints
    assert not c.reached(2000, 50, [0.2, 0.5, 0.6, 0.7])    # still improving
    assert c.reached(2000, 50, [0.2, 0.70, 0.72, 0.74])     # stable within epsilon
    assert not c.reached(2000, 50, [0.0, 0.0, 0.0])         # never succeeded: not converged
    assert not Convergence().reached(10**9, 10**6, [0.9] * 10)  # min_frames None: never stop
