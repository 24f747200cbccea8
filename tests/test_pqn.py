"""Tests of PQN (npvdqn.core.pqn, npvdqn.core.pqn_member) on hand-worked numbers: the λ-return
with a termination and a truncation for two discounts, its λ = 0 and λ = 1 ends, the loss, the
ε schedule, a head per discount; the bad inputs; and one short NPV-PQN run on CartPole."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_checkpoint import assert_identical

from npvdqn.cli import main
from npvdqn.config import Config, ConfigError
from npvdqn.core import pqn
from npvdqn.core.actor_critic import Rollout
from npvdqn.core.pqn_member import epsilon_at_vector_step, rollout_targets
from npvdqn.io import checkpoint
from npvdqn.runners.compiled import make_trainer, seed_keys

# One environment, 5 steps: step 1 terminates, step 3 is cut by a time limit.
REWARD = jnp.array([1.0, 2.0, 3.0, 4.0, 5.0])
TERMINATED = jnp.array([False, True, False, False, False])
TRUNCATED = jnp.array([False, False, False, True, False])
# max_a Q(s'_t, a) of the true next observations: at step 1 a terminal one (never read), at
# step 3 the final observation before the reset, at step 4 the one after the rollout's end.
MAX_Q = jnp.array([10.0, 20.0, 30.0, 40.0, 50.0])


@pytest.mark.parametrize("gamma, expected", [
    # γ = 0.9, λ = 0.5, backwards:
    # G₄ = 5 + 0.9·50 = 50 (the rollout's last step bootstraps);
    # G₃ = 4 + 0.9·40 = 40 (the truncation bootstraps from its final observation);
    # G₂ = 3 + 0.9·(0.5·30 + 0.5·G₃) = 3 + 0.9·35 = 34.5;
    # G₁ = 2 (the termination: no bootstrap);
    # G₀ = 1 + 0.9·(0.5·10 + 0.5·G₁) = 1 + 0.9·6 = 6.4.
    (0.9, [6.4, 2.0, 34.5, 40.0, 50.0]),
    # γ = 0.5: G₄ = 5 + 25 = 30; G₃ = 4 + 20 = 24; G₂ = 3 + 0.5·(15 + 12) = 16.5; G₁ = 2;
    # G₀ = 1 + 0.5·(5 + 1) = 4.
    (0.5, [4.0, 2.0, 16.5, 24.0, 30.0]),
])
def test_lambda_returns_by_hand_with_a_termination_and_a_truncation(gamma, expected):
    returns = pqn.lambda_returns(REWARD, TERMINATED, TRUNCATED, MAX_Q, gamma=gamma, lambda_=0.5)
    np.testing.assert_allclose(returns, expected, rtol=1e-6)
    jitted = jax.jit(pqn.lambda_returns)(REWARD, TERMINATED, TRUNCATED, MAX_Q, gamma=gamma,
                                         lambda_=0.5)
    np.testing.assert_allclose(jitted, expected, rtol=1e-6)


def test_lambda_zero_is_the_one_step_q_learning_target():
    # λ = 0: G_t = r_t + γ (1 − terminated_t) max Q(s'_t) = [1 + 9, 2, 3 + 27, 4 + 36, 5 + 45].
    returns = pqn.lambda_returns(REWARD, TERMINATED, TRUNCATED, MAX_Q, gamma=0.9, lambda_=0.0)
    np.testing.assert_allclose(returns, [10.0, 2.0, 30.0, 40.0, 50.0], rtol=1e-6)


def test_lambda_one_is_the_monte_carlo_return_where_the_episode_terminates():
    # λ = 1, an episode that terminates at its last step: the Q-values are never read.
    # G₂ = 3; G₁ = 2 + 0.9·3 = 4.7; G₀ = 1 + 0.9·4.7 = 5.23.
    returns = pqn.lambda_returns(jnp.array([1.0, 2.0, 3.0]), jnp.array([False, False, True]),
                                 jnp.zeros(3, bool), jnp.array([7.0, -8.0, 1e30]), gamma=0.9,
                                 lambda_=1.0)
    np.testing.assert_allclose(returns, [5.23, 4.7, 3.0], rtol=1e-6)


def test_squared_td_loss_by_hand():
    # ½ mean((1 − 0)², (1 − 3)²) = ½ · (1 + 4) / 2 = 1.25.
    assert float(pqn.squared_td_loss(jnp.array([1.0, 1.0]), jnp.array([0.0, 3.0]))) == 1.25


def test_epsilon_falls_over_the_first_updates_by_vector_step():
    # 64 updates of 2 envs × 4 steps (steps 512): ε from 1 to 0.2 over 0.25 · 64 = 16 updates;
    # vector step 40 is in update 10: ε = 1 − 0.8 · 10/16 = 0.5; from update 16 on 0.2.
    config = Config(algo="pqn", env="cartpole", seeds=1, steps=512, eval_every=512,
                    pqn_num_envs=2, pqn_num_steps=4, pqn_minibatches=1, pqn_eps_decay=0.25)
    eps = [float(epsilon_at_vector_step(config, v)) for v in (0, 3, 40, 64, 255)]
    np.testing.assert_allclose(eps, [1.0, 1.0, 0.5, 0.2, 0.2], rtol=1e-6)


def test_each_head_has_its_own_discount_in_its_lambda_return():
    """Two heads whose Q-values are all 10: each head's λ-return (λ = 0.5, rewards scaled by
    0.1) over one environment's 3 steps, step 1 terminating."""
    config = Config(algo="npv-pqn", env="cartpole", seeds=1, steps=96, eval_every=96,
                    gamma=0.9, gamma_short=(0.5,), pqn_num_envs=1, pqn_num_steps=3,
                    pqn_minibatches=1, pqn_lambda=0.5, pqn_reward_scale=0.1)

    def apply(params, obs):  # Q [H, ..., A]: 10 everywhere
        return jnp.full((2, *obs.shape[:-1], 2), 10.0)

    network = type("Net", (), {"apply": staticmethod(apply)})
    rollout = Rollout(jnp.zeros((3, 1, 4)), jnp.zeros((3, 1), jnp.int32),
                      jnp.array([[10.0], [20.0], [30.0]]), jnp.array([[False], [True], [False]]),
                      jnp.zeros((3, 1), bool), jnp.zeros((3, 1, 4)))
    targets, q_taken = rollout_targets(config, network, None, rollout)
    # Scaled rewards [1, 2, 3]. γ = 0.9: G₂ = 3 + 9 = 12; G₁ = 2; G₀ = 1 + 0.9·(5 + 1) = 6.4.
    # γ = 0.5: G₂ = 3 + 5 = 8; G₁ = 2; G₀ = 1 + 0.5·(5 + 1) = 4.
    np.testing.assert_allclose(targets[:, :, 0], [[6.4, 2.0, 12.0], [4.0, 2.0, 8.0]], rtol=1e-6)
    np.testing.assert_allclose(q_taken, 10.0)


@pytest.mark.parametrize("fields, message", [
    ({"pqn_lambda": 1.5}, "invalid pqn_lambda=1.5: must be in [0.0, 1.0]"),
    ({"pqn_lambda": -0.1}, "invalid pqn_lambda=-0.1: must be in [0.0, 1.0]"),
    ({"pqn_minibatches": 3}, "invalid pqn_minibatches=3: must divide pqn_num_envs * "
                             "pqn_num_steps = 2,048"),
    ({"lr": 1e-3}, "invalid lr=0.001: is for algo=dqn or npv, not algo=pqn (PQN's own fields "
                   "are the pqn_* ones)"),
    ({"buffer_size": 100}, "invalid buffer_size=100: is for algo=dqn or npv, not algo=pqn"),
    ({"ppo_lr": 1e-3}, "invalid ppo_lr=0.001: is for algo=ppo or npv-ppo, not algo=pqn"),
    ({"gamma_short": (0.5,)}, "invalid gamma_short=(0.5,): is for algo=npv-pqn"),
    ({"acting": "largest"}, "invalid acting='largest': needs algo=npv, npv-ppo or npv-pqn"),
    ({"eval_every": 5_000, "steps": 500_000},
     "invalid eval_every=5000: must be a multiple of pqn_num_envs=32 (e.g. 800 or 4,000, "
     "which divide steps=500,000)"),
    ({"steps": 1_024, "eval_every": 1_024}, "invalid steps=1024: must be >= pqn_num_envs * "
                                            "pqn_num_steps = 2,048 (one rollout)"),
    ({"pqn_eps_end": 2.0}, "invalid pqn_eps_end=2.0: must be in [0.0, 1.0]"),
    ({"pqn_hidden": ()}, "invalid pqn_hidden=(): must be one or more integers >= 1"),
    ({"env": "gymnasium:CartPole-v1"}, "PQN runs compiled environments only"),
])
def test_bad_pqn_inputs_are_one_line_errors(fields, message):
    settings = {"algo": "pqn", "env": "cartpole", "steps": 4_096, "eval_every": 4_096,
                **fields}
    with pytest.raises(ConfigError) as error:
        Config(**settings)
    assert message in str(error.value)
    assert "\n" not in str(error.value)


@pytest.mark.parametrize("flags", [
    ["--pqn-lambda", "1.5"], ["--pqn-minibatches", "3"], ["--lr", "0.001"],
    ["--target-update-every", "100"], ["--eval-every", "1000"], ["--gamma-short", "0.5"]])
def test_a_bad_pqn_flag_exits_2_with_one_line(flags, capsys):
    args = ["train", "--algo", "pqn", "--steps", "4096", "--eval-every", "4096", *flags]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("npvdqn: error: invalid ") and err.count("\n") == 1, err


def test_pqn_fields_are_refused_for_other_algos():
    with pytest.raises(ConfigError, match="invalid pqn_lambda=0.5: is for algo=pqn or "
                                          "npv-pqn, not algo=dqn"):
        Config(algo="dqn", pqn_lambda=0.5)


# NPV-PQN on CartPole with purejaxql's network, rollout and optimiser, 2 seeds, 64,000 steps:
# an evaluation every 3,200 steps, so rollouts of 2,048 go on across periods. The `gap`
# ambiguity, since with two actions eq. 11's ratio never lets the short head act.
LEARNS = Config(algo="npv-pqn", env="cartpole", seeds=2, steps=64_000, eval_every=3_200,
                eval_episodes=4, ambiguity="gap")


def test_npv_pqn_learns_cartpole_acts_by_its_short_head_and_resumes_bit_for_bit(tmp_path):
    trainer = make_trainer(LEARNS)
    period = jax.jit(trainer.period)
    keys = seed_keys(LEARNS)
    runners, outputs = jax.jit(trainer.init)(keys), []
    for p in range(LEARNS.num_evals):
        runners, output = period(runners, keys, p)
        outputs.append(output)
        if p == 16:  # mid-rollout: 54,400 steps, 26 rollouts and 1,152 transitions of the
            # 27th; late, so that the resumed part (and CI's time) is short
            saved = checkpoint.load(checkpoint.save(
                tmp_path / "checkpoint", checkpoint.Checkpoint(LEARNS, p + 1, runners, outputs)))
    resumed = saved.runners
    for p in range(saved.periods_done, LEARNS.num_evals):
        resumed, output = period(resumed, keys, p)
        assert_identical(output, outputs[p])
    assert_identical(resumed, runners)

    final = np.asarray(outputs[-1].eval_returns).mean()
    assert final >= 200.0, final  # a random policy scores about 22
    differed = np.concatenate([np.asarray(o.steps.differed) for o in outputs], axis=1)
    assert 0.0 < differed.mean() < 0.5
