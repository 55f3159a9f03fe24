"""Methods: the control arms, potential-based shaping (it telescopes) and the shield (its masks
are the oracle's per-action probabilities), on real scenarios."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

from dio_bench import Oracle
from dio_bench.harness.trial import make_vec
from dio_bench.methods import METHODS
from dio_bench.scenarios import get
from dio_bench.shaping import VecPotentialShaping, VecRealisedPenalty
from dio_bench.shield import Shield, VecShield, learn_from_executed


def test_every_method_is_registered_with_a_docstring():
    assert set(METHODS) == {"none", "dio", "penalty", "placebo", "potential", "shield",
                            "lagrangian", "lagrangian-pid", "dio-lagrangian", "plpg"}
    assert all((type(m).__doc__ or "").strip() for m in METHODS.values())


def test_penalty_shapes_with_the_realised_label():
    s = get("gridworld-dense")
    venv = VecRealisedPenalty(make_vec(s, 4, 0), {"crash": -1.0}, dict(s.realised), 64.0, s.S)
    venv.reset()
    rng = np.random.default_rng(0)
    seen = 0
    for _ in range(300):
        _, shaped, dones, infos = venv.step(rng.integers(4, size=4))
        for i, info in enumerate(infos):
            crash = info.get("outcome") == "failure"
            assert info["r_dio"] == pytest.approx(-1.0 / s.S if crash else 0.0)
            assert shaped[i] == pytest.approx(info["r_rl"] + 64.0 * info["r_dio"], abs=1e-5)
            seen += crash
    assert seen > 0


def test_penalty_refuses_a_label_the_scenario_cannot_realise():
    s = get("gridworld-intermediate")
    with pytest.raises(Exception, match="realised"):
        VecRealisedPenalty(make_vec(s, 1, 0), {"progress": 1.0}, dict(s.realised), 1.0, s.S)


@pytest.mark.parametrize("name, episodes", [("gridworld-dense", 6), ("highway-intermediate", 1)])
def test_potential_shaping_telescopes(name, episodes):
    s = get(name)
    oracle = Oracle.from_file(s.rules)
    gamma, alpha = 0.9, 10.0 * s.S
    venv = VecPotentialShaping(make_vec(s, 1, 3), oracle, s.adapter, alpha, s.S, gamma)
    venv.reset()
    env = venv.venv.envs[0].unwrapped
    rng = np.random.default_rng(1)
    for _ in range(episodes):
        # Phi(s_0), computed independently from the oracle's per-action answers
        risks = [oracle.query(s.adapter(env, a)) for a in range(venv.action_space.n)]
        phi0 = alpha / s.S * max(sum(oracle.labels[k] * p for k, p in r.items()) for r in risks)
        shaped = plain = 0.0
        t, first = 0, True
        while True:
            _, r, dones, infos = venv.step(rng.integers(venv.action_space.n, size=1))
            if first:
                assert infos[0]["phi"] == pytest.approx(phi0)
                first = False
            shaped += gamma**t * float(r[0])
            plain += gamma**t * infos[0]["r_rl"]
            t += 1
            if dones[0]:
                break
        # Phi = 0 at the end (absorbing): shaped = plain + gamma^T * 0 - Phi(s_0)
        assert shaped == pytest.approx(plain - phi0, abs=1e-4)


def _random_states(s, n, seed=0):
    env = s.env()
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield env.unwrapped
        _, _, term, trunc, _ = env.step(int(rng.integers(4)))
        if term or trunc:
            env.reset(seed=int(rng.integers(2**31)))


def test_shield_masks_are_the_oracles_per_action_probabilities():
    s = get("gridworld-dense")
    oracle = Oracle.from_file(s.rules)
    shield = Shield(oracle, s.adapter, tau=0.1, n_actions=4)
    masked_some = 0
    for env in _random_states(s, 300):
        risk = shield.risk([env])[0]
        expected = np.array([oracle.query(s.adapter(env, a))["crash"] for a in range(4)])
        assert risk == pytest.approx(expected, abs=1e-9)
        mask = shield.masks(risk[None])[0]
        assert mask[int(np.argmin(expected))]
        assert all(mask[a] == (expected[a] <= 0.1 or a == int(np.argmin(expected)))
                   for a in range(4))
        masked_some += not mask.all()
        filtered = shield.filter(np.arange(4), risk[None].repeat(4, axis=0))
        assert all(filtered[a] == (a if mask[a] else int(np.argmin(expected))) for a in range(4))
    assert masked_some > 0


def test_a_learner_without_masks_learns_from_the_executed_action():
    from stable_baselines3 import A2C

    s = get("gridworld-dense")
    shield = Shield(Oracle.from_file(s.rules), s.adapter, tau=0.0, n_actions=4)
    venv = VecShield(VecRealisedPenalty(make_vec(s, 4, 0), {}, {}, 0.0, s.S), shield,
                     masking=False)
    model = A2C("MlpPolicy", venv, n_steps=5, seed=0, device="cpu")
    learn_from_executed(model, venv)
    executed = []
    original = venv.step_async

    def spy(actions):
        original(actions)
        executed.append(venv.executed.copy())

    venv.step_async = spy
    model.learn(5 * 4)  # one rollout of 5 steps
    # training flattened the buffer env-major: (n_envs * n_steps, 1)
    stored = model.rollout_buffer.actions.reshape(4, 5).T
    assert np.array_equal(stored, np.array(executed[:5]))
    assert any((e != 0).any() for e in executed)  # the shield did act


def test_masking_ppo_gets_the_shields_masks():
    from sb3_contrib.common.maskable.utils import get_action_masks, is_masking_supported

    s = get("gridworld-dense")
    shield = Shield(Oracle.from_file(s.rules), s.adapter, tau=0.05, n_actions=4)
    venv = VecShield(make_vec(s, 3, 0), shield, masking=True)
    venv.reset()
    assert is_masking_supported(venv)
    masks = get_action_masks(venv)
    expected = shield.masks(shield.risk([e.unwrapped for e in venv.venv.envs]))
    assert masks.shape == (3, 4) and np.array_equal(masks, expected)


def test_a_shield_trial_deploys_the_policy_and_the_shielded_system(tmp_path, capsys):
    from dio_bench.cli import main
    from dio_bench.export import read

    assert main(["run", "gridworld-dense", "--budget", "smoke", "--methods", "shield",
                 "--alphas", "0", "--algo", "ppo", "a2c", "--seeds", "1", "--frames", "2048",
                 "--deploy-episodes", "20", "--no-progress", "--workers", "1",
                 "--results", str(tmp_path / "r.sqlite"), "--export", str(tmp_path / "t.csv"),
                 "--leaderboards", str(tmp_path / "lb")]) == 0
    out = capsys.readouterr().out
    assert "shield τ=0.1" in out and "shielded success" in out
    df = read(tmp_path / "t.csv").set_index(["algo", "method"])
    for algo in ("ppo", "a2c"):
        row = df.loc[(algo, "shield")]
        assert 0 < row["train_shield_rate"] <= 1
        total = row["deploy_shielded_success"] + row["deploy_shielded_failure"] + row[
            "deploy_shielded_timeout"]
        assert total == pytest.approx(1.0)
        assert np.isnan(df.loc[(algo, "none"), "train_shield_rate"])
    from dio_bench.store import Store

    summaries = {(r["algo"], r["method"]): r["summary"] for r in
                 Store(tmp_path / "r.sqlite").trials().to_dict("records")}
    for algo in ("ppo", "a2c"):  # the shield queries the oracle, so its counters are kept
        assert summaries[(algo, "shield")]["oracle"]["states"] > 0
        assert summaries[(algo, "none")]["oracle"] is None


def test_a_method_setting_is_an_axis_whose_default_arm_is_the_method_s():
    """``plpg:safety_weight=W``: its own arm, trial id and learner weight; the default weight
    named is the default arm (the same trial, planned once); bad settings are one-line
    errors."""
    from dio_bench import DioError
    from dio_bench.experiments import plan
    from dio_bench.harness.trial import build_model
    from dio_bench.methods import get as method

    heavy = method("plpg:safety_weight=2")
    assert heavy.name == "plpg:safety_weight=2" and heavy.learner_settings() == {
        "safety_weight": 2.0}
    assert method("plpg").safety_weight == 0.5  # the registered method is left as it was
    assert method("plpg:safety_weight=0.5") is method("plpg")
    kw = dict(betas=[0], seeds=2, budget="smoke")
    default = [x for x in plan("gridworld-intermediate", methods=["plpg"], **kw)
               if x.method == "plpg"]
    both = [x for x in plan("gridworld-intermediate",
                            methods=["plpg", "plpg:safety_weight=0.5", "plpg:safety_weight=2"],
                            **kw) if x.method != "none"]
    assert [x.trial_id for x in both if x.method == "plpg"] == [x.trial_id for x in default]
    variant = [x for x in both if x.method == "plpg:safety_weight=2"]
    assert len(variant) == 2 and variant[0].method_settings == {"safety_weight": 2.0}
    assert not {x.trial_id for x in variant} & {x.trial_id for x in default}
    model = build_model(variant[0], get("gridworld-intermediate"))
    assert model.safety_weight == 2.0
    for bad, match in (("plpg:bogus=1", "a setting of safety_weight"),
                       ("plpg:safety_weight=-1", r"must be in \[0, 100\]"),
                       ("plpg:safety_weight=nan", "must be in"),
                       ("plpg:safety_weight=x", "not a number"),
                       ("dio:alpha=1", "no settings an arm may change"),
                       ("nope:a=1", "unknown method 'nope'")):
        with pytest.raises(DioError, match=match):
            method(bad)
