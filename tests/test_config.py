"""Config validation: each bad field is named with its value and what is allowed."""

from __future__ import annotations

import dataclasses

import pytest

from npvdqn import Config, ConfigError


@pytest.mark.parametrize(("changes", "field"), [
    (dict(gamma_short=0.99), "gamma_short"),
    (dict(gamma_short=0.995), "gamma_short"),
    (dict(k=0.0), "k"),
    (dict(k=-1.0), "k"),
    (dict(env="mountain car"), "env"),
    (dict(env="gymnax:"), "env"),
    (dict(rule="both"), "rule"),
    (dict(ambiguity="entropy"), "ambiguity"),
    (dict(steps=900), "steps"),
    (dict(batch_size=20_000), "buffer_size"),
    (dict(eval_every=3_000), "steps"),
    (dict(seeds=0), "seeds"),
    (dict(hidden=()), "hidden"),
    (dict(eps_end=1.5), "eps_end"),
    (dict(tau=0.0), "tau"),
    # the DQN family and the N heads: the bad combinations
    (dict(gamma_short=(0.99, 0.7)), "gamma_short"),  # a short discount >= gamma
    (dict(gamma_short=(0.7, 0.9)), "gamma_short"),  # not decreasing
    (dict(gamma_short=()), "gamma_short"),
    (dict(n_step=0), "n_step"),
    (dict(mix_p=1.5), "mix_p"),
    (dict(algo="dqn", acting="hyperbolic"), "acting"),  # hyperbolic with one head
    (dict(acting="softmax"), "acting"),
    (dict(per=True, per_alpha=-0.1), "per_alpha"),
    (dict(per_beta=1.5), "per_beta"),
    (dict(hyperbolic_k=0.0), "hyperbolic_k"),
    (dict(steps=4_000_000_000), "steps"),  # the step counter is int32
    (dict(buffer_size=10**12), "buffer_size"),
    (dict(on_divergence="ignore"), "on_divergence"),
    # the rest of the family (issue 31)
    (dict(distributional="c51", atoms=1), "atoms"),
    (dict(distributional="c51", v_min=5.0, v_max=5.0), "v_max"),
    (dict(distributional="c51", v_min=10.0, v_max=-10.0), "v_max"),
    (dict(distributional="qr", quantiles=0), "quantiles"),
    (dict(distributional="c51", loss="huber"), "loss"),  # C51 learns by cross-entropy
    (dict(distributional="qr", loss="huber"), "loss"),
    (dict(distributional="iqn"), "distributional"),
    (dict(distributional="c51", gamma=1.0), "gamma"),  # a short support scaled by 1 - gamma
    (dict(noisy=True, noisy_sigma0=0.0), "noisy_sigma0"),
    (dict(gamma_schedule="shrinking"), "gamma_schedule"),
    (dict(gamma_schedule="growing", gamma_start=0.995), "gamma_start"),  # its end is below it
    (dict(gamma_schedule="growing", gamma_start=0.6), "gamma_start"),  # below gamma_short
    (dict(gamma_schedule="growing", gamma_growth=1.0), "gamma_growth"),
])
def test_bad_field_is_named(changes, field):
    with pytest.raises(ConfigError) as caught:
        Config(**changes)
    assert caught.value.field == field
    assert field in str(caught.value)


def test_defaults_are_the_papers():
    cfg = Config()
    assert (cfg.gamma, cfg.gamma_short, cfg.k, cfg.buffer_size, cfg.batch_size) == (
        0.99, (0.7,), 2.0, 10_000, 32)
    assert (cfg.acting, cfg.n_step, cfg.per, cfg.dueling) == ("npv", 1, False, False)
    assert (cfg.lr, cfg.hidden, cfg.loss, cfg.target_update_every) == (1e-4, (120, 84), "mse", 500)
    assert (cfg.eps_start, cfg.eps_end, cfg.exploration_fraction) == (1.0, 0.05, 0.5)
    assert (cfg.learning_starts, cfg.train_every, cfg.steps, cfg.seeds) == (1_000, 1, 100_000, 10)
    assert (cfg.rule, cfg.ambiguity, cfg.layout) == ("paper", "range", "separate")


def test_derived_values():
    assert Config(algo="dqn").gammas == (0.99,)
    assert Config(algo="npv", gamma_short=0.8).gammas == (0.99, 0.8)
    assert Config(algo="npv", gamma_short=(0.9, 0.7)).gammas == (0.99, 0.9, 0.7)
    assert Config(algo="npv", gamma_short=(0.9, 0.7)).num_horizons == 3
    # One short discount is one spelling, whether given as a number, a list or a tuple (a
    # config.json written before N heads holds a number).
    assert Config(gamma_short=0.8) == Config(gamma_short=[0.8]) == Config(gamma_short=(0.8,))
    assert Config.from_dict({"gamma_short": 0.8}).gamma_short == (0.8,)
    assert Config(seed=5, seeds=3).seed_list == [5, 6, 7]


def test_round_trip_through_dict():
    cfg = Config(env="gridworld", hidden=(64, 64), gamma_short=0.8)
    assert Config.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError):
        Config.from_dict({**cfg.to_dict(), "learning_rate": 1.0})


def test_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        Config().gamma = 0.5  # type: ignore[misc]
