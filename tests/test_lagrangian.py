"""PPO-Lagrangian: the multiplier's dynamics on synthetic costs, the cost advantages against a
hand computation, the advantage PPO trains on, and what enters the trial id."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dio_bench import methods
from dio_bench.errors import DioError
from dio_bench.harness.trial import make_vec
from dio_bench.lagrangian import (Multiplier, PPOLagrangian, VecConstraint, combined_advantages,
                                  gae)
from dio_bench.scenarios import get


@pytest.mark.parametrize("pid", [None, (0.1, 0.01, 0.01)])
def test_lambda_rises_above_the_limit_and_decays_to_zero_below(pid):
    m = Multiplier(limit=0.1, lr=0.05, pid=pid)
    for _ in range(50):
        m.update(0.6)  # the cost is above the limit
    assert m.trace == sorted(m.trace) and m.value > 5 * m.trace[0] > 0
    high = m.value
    for _ in range(400):
        m.update(0.0)  # and then below
    assert m.value == 0.0 and max(m.trace[50:]) <= high + 1e-12
    assert all(v >= 0 for v in m.trace)


def test_dual_ascent_is_the_projected_gradient_step():
    m = Multiplier(limit=0.2, lr=0.5, value=0.1)
    assert m.update(0.4) == pytest.approx(0.1 + 0.5 * 0.2)
    assert m.update(0.0) == pytest.approx(0.1)
    assert m.update(0.0) == 0.0  # 0.1 - 0.1, and below it stays projected onto lambda >= 0
    assert m.update(0.0) == 0.0


def test_pid_multiplier_matches_its_definition():
    m = Multiplier(limit=0.1, pid=(1.0, 0.5, 2.0))
    assert m.update(0.3) == pytest.approx(1.0 * 0.2 + 0.5 * 0.2 + 2.0 * 0.0)
    assert m.update(0.5) == pytest.approx(1.0 * 0.4 + 0.5 * 0.6 + 2.0 * 0.2)
    assert m.update(0.1) == pytest.approx(0.0 + 0.5 * 0.6 + 0.0)


def test_cost_advantages_by_hand():
    """Two envs, three steps; env 1's episode ends after step 0 (a new one starts at 1)."""
    gamma, lam = 0.9, 0.8
    c = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    v = np.array([[0.5, 0.2], [0.4, 0.3], [0.1, 0.6]])
    starts = np.array([[1.0, 1.0], [0.0, 1.0], [0.0, 0.0]])
    last_v, last_done = np.array([0.7, 0.9]), np.array([0.0, 1.0])
    # env 0: no episode ends: delta_t = c_t + gamma v_{t+1} - v_t
    d0 = [1 + 0.9 * 0.4 - 0.5, 0 + 0.9 * 0.1 - 0.4, 0 + 0.9 * 0.7 - 0.1]
    a0 = [0, 0, d0[2]]
    a0[1] = d0[1] + gamma * lam * a0[2]
    a0[0] = d0[0] + gamma * lam * a0[1]
    # env 1: step 0 ends its episode (step 1 starts one), step 2 ends the last
    d1 = [0 - 0.2, 1 + 0.9 * 0.6 - 0.3, 0 - 0.6]
    a1 = [d1[0], d1[1] + gamma * lam * d1[2], d1[2]]
    got = gae(c, v, starts, last_v, last_done, gamma, lam)
    np.testing.assert_allclose(got[:, 0], a0)
    np.testing.assert_allclose(got[:, 1], a1)


def test_the_policy_trains_on_the_lagrangian_advantage(monkeypatch):
    """After a rollout the buffer holds (A_r - lambda A_c) / (1 + lambda): A_r as PPO computed
    it (returns - values), A_c by GAE on the recorded costs and the cost critic's values. PPO's
    clipped surrogate reads exactly this buffer, so this is the loss of PPO-Lagrangian."""
    scenario = get("gridworld-intermediate")
    multiplier = Multiplier(limit=0.1, lr=0.0, value=0.5)
    costs = iter(np.random.default_rng(0).random((1000, 2)))
    venv = VecConstraint(make_vec(scenario, 2, seed=0), multiplier,
                         expected=lambda envs, actions: next(costs))
    model = PPOLagrangian("MlpPolicy", venv, n_steps=16, batch_size=16, n_epochs=1, seed=0,
                          device="cpu")
    monkeypatch.setattr(model, "_fit_cost_critic", lambda obs, returns: None)
    monkeypatch.setattr(model, "train", lambda: None)  # the buffer as the update reads it
    model.learn(total_timesteps=32)  # one rollout of 16 steps x 2 envs
    buf = model.rollout_buffer
    reward_adv = buf.returns - buf.values
    obs = buf.observations.reshape(32, -1)
    values = model._cost_values(obs).reshape(16, 2)
    recorded = np.stack(venv.steps[-16:])
    cost_adv = gae(recorded, values, buf.episode_starts, model._cost_values(model._last_obs),
                   model._last_episode_starts.astype(float), model.gamma, model.gae_lambda)
    np.testing.assert_allclose(buf.advantages, (reward_adv - 0.5 * cost_adv) / 1.5, rtol=1e-5,
                               atol=1e-5)
    assert not np.allclose(cost_adv, 0)


def test_combined_advantage_at_lambda_zero_is_ppo_s():
    a, c = np.array([1.0, -2.0]), np.array([3.0, 4.0])
    np.testing.assert_array_equal(combined_advantages(a, c, 0.0), a)
    np.testing.assert_allclose(combined_advantages(a, c, 1.0), [-1.0, -3.0])


def test_the_cost_limit_enters_the_id_and_the_rules_world_does_not(tmp_path):
    from dio_bench.harness.plan import Cell, specify

    scenario = get("gridworld-intermediate")

    def spec(s, method="lagrangian", rules=None):
        m = methods.get(method)
        return specify([Cell(scenario=s, method=method, algo="ppo", hyperparams={"n_envs": 2},
                             alpha=0.0, seed=0, budget="smoke", frames=64, deploy_episodes=1,
                             rules=rules or m.rules(s, None))])[0]

    base = spec(scenario)
    assert base.identity()["method"]["settings"] == {"cost_limit": 0.1, "lambda_lr": 0.05}
    stricter = spec(dataclasses.replace(scenario, cost_limit=0.05))
    assert stricter.trial_id != base.trial_id
    assert spec(scenario, "dio-lagrangian").trial_id != base.trial_id
    with pytest.raises(DioError, match="declares no cost_limit"):
        spec(dataclasses.replace(scenario, cost_limit=None))
    # the dio arm's id carries no settings: the records of every committed trial are unchanged
    assert "settings" not in spec(scenario, "dio").identity()["method"]


def test_constrained_methods_need_a_constrained_learner():
    from dio_bench import algorithms

    with pytest.raises(DioError, match="a2c has no constrained learner"):
        algorithms.get("a2c").cls(variant="constrained")
