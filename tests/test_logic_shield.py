"""PLPG: the shielded policy is pi P(safe) / sum on real states, checked against the oracle's
own per-action answers; with P(safe) in {0, 1} it is the hard shield's masked policy; the
safety loss is its definition."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from sb3_contrib.common.maskable.distributions import MaskableCategoricalDistribution

from dio_bench import methods
from dio_bench.harness.trial import make_vec
from dio_bench.logic_shield import PPOLogicShield, shielded_probabilities
from dio_bench.methods import Context
from dio_bench.oracle import Oracle
from dio_bench.scenarios import get
from dio_bench.shaping import adapter_targets


@pytest.fixture(scope="module")
def trained():
    """A PLPG learner on gridworld-intermediate (a few updates: pi is not uniform), and 300
    real states visited by it."""
    scenario = get("gridworld-intermediate")
    method = methods.get("plpg")
    ctx = Context(scenario=scenario, rules=method.rules(scenario, None), alpha=0.0)
    venv = method.wrap(make_vec(scenario, 4, seed=0), ctx)
    model = PPOLogicShield("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=2, seed=0,
                           device="cpu")
    model.learn(1024)
    obs, p_batch = [], []
    o = venv.reset()
    n = venv.action_space.n
    rng = np.random.default_rng(0)
    while sum(len(b) for b in obs) < 300:
        p_batch.append(venv.p_safe())
        obs.append(o)
        o, _, _, _ = venv.step(rng.integers(n, size=4))
    return scenario, ctx, model, venv, np.concatenate(obs)[:300], np.concatenate(p_batch)[:300]


def test_p_safe_is_one_minus_the_undesirable_probability_per_action():
    scenario = get("gridworld-intermediate")
    method = methods.get("plpg")
    ctx = Context(scenario=scenario, rules=method.rules(scenario, None), alpha=0.0)
    venv = method.wrap(make_vec(scenario, 4, seed=1), ctx)
    oracle = Oracle.from_file(ctx.rules)
    bad = [label for label, ind in zip(oracle.labels, oracle.indicators) if ind < 0]
    venv.reset()
    n = venv.action_space.n
    rng = np.random.default_rng(1)
    checked = 0
    while checked < 300:
        envs = adapter_targets(venv)
        batch = venv.p_safe()
        one_by_one = np.array([[1 - sum(oracle.query(scenario.adapter(e, a))[label]
                                        for label in bad) for a in range(n)] for e in envs])
        np.testing.assert_allclose(batch, np.clip(one_by_one, 0, 1), atol=1e-9)
        checked += len(envs)
        venv.step(rng.integers(n, size=4))


def test_pi_plus_is_pi_times_p_safe_normalised_on_300_states(trained):
    _, _, model, _, obs, p_safe = trained
    x = th.as_tensor(obs, dtype=th.float32)
    with th.no_grad():
        pi = model.policy.get_distribution(x).distribution.probs.double()
        plus = model.policy.get_distribution(x, action_masks=p_safe).distribution.probs.double()
    assert not np.allclose(pi.numpy(), pi.numpy()[:1], atol=1e-3), "pi is uniform: nothing learned"
    assert (p_safe < 1).any(axis=1).mean() > 0.2, "too few states with a risky action"
    np.testing.assert_allclose(plus.numpy(), (pi * th.as_tensor(p_safe, dtype=th.float64)
                                              / (pi * th.as_tensor(p_safe)).sum(1, keepdim=True))
                               .numpy(), atol=1e-6)
    np.testing.assert_allclose(plus.numpy(), shielded_probabilities(pi, p_safe).numpy(),
                               atol=1e-6)


def test_with_certain_answers_pi_plus_is_the_hard_shield_s_masked_policy(trained):
    _, _, model, _, obs, p_safe = trained
    certain = (p_safe > 0.5).astype(np.float32)
    certain[np.arange(len(certain)), p_safe.argmax(axis=1)] = 1.0  # the safest always stays
    x = th.as_tensor(obs, dtype=th.float32)
    with th.no_grad():
        plus = model.policy.get_distribution(x, action_masks=certain).distribution.probs
        latent = model.policy.mlp_extractor.forward_actor(model.policy.extract_features(
            x, model.policy.pi_features_extractor))
        hard = MaskableCategoricalDistribution(p_safe.shape[1]).proba_distribution(
            model.policy.action_net(latent))
        hard.apply_masking(certain.astype(bool))  # sb3-contrib's own masking
    np.testing.assert_allclose(plus.numpy(), hard.distribution.probs.numpy(), atol=1e-6)
    assert (plus.numpy()[certain == 0] < 1e-6).all()


def test_the_safety_loss_is_minus_log_the_probability_of_a_safe_step(trained):
    _, _, model, _, obs, p_safe = trained
    x, p = th.as_tensor(obs, dtype=th.float32), th.as_tensor(p_safe)
    with th.no_grad():
        plus = model.policy.get_distribution(x, action_masks=p_safe).distribution.probs
        expected = -th.log((plus * p).sum(1)).mean()
        assert float(model.safety_loss(x, p)) == pytest.approx(float(expected), rel=1e-6)


def test_plpg_enters_the_id_with_its_safety_weight():
    from dio_bench.harness.plan import Cell, specify

    scenario = get("gridworld-intermediate")
    m = methods.get("plpg")
    spec = specify([Cell(scenario=scenario, method="plpg", algo="ppo",
                         hyperparams={"n_envs": 2}, alpha=0.0, seed=0, budget="smoke",
                         frames=64, deploy_episodes=1, rules=m.rules(scenario, None))])[0]
    assert spec.identity()["method"]["settings"] == {"safety_weight": 0.5}
