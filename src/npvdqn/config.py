"""The one typed, frozen configuration of a training run, and its validation.

Every hyperparameter of docs/decisions.md is a field here with the paper-faithful default. The
dataclass doubles as the CLI (tyro reads the field docstrings as `--help` text). Nothing writes
into a Config after it is built; derived values are properties.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from typing import Literal, get_args

from npvdqn.envs.gridworld import PatrolGridParams
from npvdqn.envs.registry import GYMNASIUM_PREFIX, check_env_name
from npvdqn.errors import ConfigError

# Each set of allowed values once: the type of its field, and the tuple validation reads.
Algo = Literal["dqn", "npv", "ppo", "npv-ppo", "pqn", "npv-pqn"]
Rule = Literal["paper", "intent"]
Ambiguity = Literal["range", "gap"]
Layout = Literal["separate", "shared"]
Loss = Literal["mse", "huber"]
Acting = Literal["npv", "largest", "mix", "hyperbolic", "perturb"]
Priority = Literal["long", "max", "mean"]
Distributional = Literal["none", "c51", "qr"]
GammaSchedule = Literal["none", "growing"]
ALGOS, RULES, AMBIGUITIES, LAYOUTS, LOSSES, ACTINGS, PRIORITIES = (
    get_args(t) for t in (Algo, Rule, Ambiguity, Layout, Loss, Acting, Priority))
DISTRIBUTIONALS, GAMMA_SCHEDULES = get_args(Distributional), get_args(GammaSchedule)
OnDivergence = Literal["stop", "warn"]
ON_DIVERGENCE = get_args(OnDivergence)
Activation = Literal["tanh", "relu"]
ACTIVATIONS = get_args(Activation)
SHORT_HORIZON_ALGOS = ("npv", "npv-ppo", "npv-pqn")  # the algos that learn gamma_short's
PPO_ALGOS = ("ppo", "npv-ppo")
PQN_ALGOS = ("pqn", "npv-pqn")
PPO_ACTINGS = ("npv", "largest", "mix", "perturb")  # docs/decisions.md, "PPO's two horizons"
DQN_ONLY = ("hidden", "lr", "loss", "huber_delta", "double_q", "dueling", "n_step", "per",
            "per_alpha", "per_beta", "per_priority", "hyperbolic_k", "buffer_size",
            "batch_size", "learning_starts", "train_every", "target_update_every",
            "eps_start", "eps_end", "exploration_fraction",
            "distributional", "atoms", "v_min", "v_max", "quantiles", "noisy", "noisy_sigma0",
            "gamma_schedule", "gamma_start", "gamma_growth", "gamma_every")
"""The fields that mean nothing for PPO (replay, targets, ε-greedy, the Q-network's own size
and rate): a PPO config refuses any of them away from its default."""
INT32_MAX = 2**31 - 1  # the compiled program counts steps and replay slots in int32

__all__ = ["PRESETS", "Config", "ConfigError", "validate"]

PRESETS: dict[str, dict] = {
    # Rainbow (Hessel et al. 2018, "Rainbow: Combining Improvements in Deep RL"), its Table 1
    # and §4 unless said: the six components, and the settings that come with them. The rest
    # (network, learning rate, replay size, schedules) stays this project's: theirs are Atari's.
    "rainbow": dict(
        distributional="c51", atoms=51, v_min=-10.0, v_max=10.0,  # Bellemare et al. 2017
        double_q=True,  # van Hasselt et al. 2016
        dueling=True,  # Wang et al. 2016
        per=True, per_alpha=0.5, per_beta=0.4,  # Table 1: ω = 0.5, β 0.4 → 1
        per_priority="long",  # the KL (here cross-entropy) loss of the head that learns Q
        n_step=3,  # Table 1: multi-step returns n = 3
        noisy=True, noisy_sigma0=0.5,  # Fortunato et al. 2018; Table 1: σ₀ = 0.5
        eps_start=0.0, eps_end=0.0,  # §4: noisy nets explore, ε = 0
    ),
}
"""Named combinations of fields (`npvdqn train --preset NAME`); flags given beside one override
its values, and a run stores the expanded fields."""


@dataclass(frozen=True)
class Config:
    """NPV-DQN / DQN training configuration (defaults: the paper's settings, docs/decisions.md)."""

    env: str = "cartpole"
    """`cartpole` (CartPole-v1 dynamics in JAX), `gridworld` (the patrol grid), `gymnasium:ID`
    (any Gymnasium env with Discrete actions and Box observations, run on the host) or
    `gymnax:ID` (a gymnax env, compiled like the built-in beds)."""
    algo: Algo = "npv"
    """`dqn`: one Q-function; `npv`: adds the short-horizon heads (`gamma_short`) and an acting
    rule (`acting`) over all heads; `ppo`: PPO for discrete actions (the `ppo_*` fields,
    PureJaxRL's `ppo.py`); `npv-ppo`: PPO with a critic per discount of `gamma_short` too, each
    with its own GAE, and the acting rule translated to policies (docs/decisions.md); `pqn`:
    PQN (the `pqn_*` fields, purejaxql's `pqn_gymnax.py`: no replay, λ-returns, LayerNorm);
    `npv-pqn`: PQN with a Q-head per discount of `gamma_short`, each with its own λ-return,
    acting by `acting` as NPV-DQN does."""
    seeds: int = 10
    """Number of independent runs (restarts), batched in one compiled program. >= 1."""
    seed: int = 0
    """First seed; the runs use seeds `seed, seed+1, …, seed+seeds-1`. >= 0."""
    steps: int = 100_000
    """Environment steps per run. A multiple of `eval_every`, > `learning_starts`. (On the
    command line a `--steps` below the default `--eval-every`, with no `--eval-every` given,
    sets `eval_every` to it: one evaluation, at the end.)"""
    envs_per_seed: int = 1
    """`gymnasium:` envs only: environments per seed, stepped together in Gymnasium's vector
    env; `steps` counts all their transitions (the same gradient steps per transition as
    with 1). >= 1; `eval_every` must be a multiple of it."""

    gamma: float = 0.99
    """Discount of the long-horizon Q-function, in (0, 1]."""
    gamma_short: tuple[float, ...] = (0.7,)
    """Discounts γ'₁ > γ'₂ > … of the short-horizon heads (npv only), each in (0, gamma): one
    (the paper's NPV-DQN) or more (`--gamma-short 0.9 0.7`); a single number is read as one."""
    k: float = 2.0
    """Exponent k of eq. 10 in the probability of taking Q''s action. > 0."""
    rule: Rule = "paper"
    """Selector rule: `paper` = eq. 10 as printed, `intent` = the text's intent
    (docs/decisions.md)."""
    ambiguity: Ambiguity = "range"
    """Ambiguity measure: `range` = eq. 11's ratio, `gap` = exp(-(1-γ)(max-second)/tau)."""
    tau: float = 1.0
    """Scale of the `gap` ambiguity, in reward units. > 0."""
    layout: Layout = "separate"
    """`separate`: one network of the DQN's size per head; `shared`: one trunk, a head each."""
    acting: Acting = "npv"
    """Who acts (npv only): `npv` the paper's selector over N heads (the short head with the
    least ambiguous maximum against Q, by `rule` and `ambiguity`); `largest` always Q (the short
    heads only learn: the auxiliary-task control); `mix` the candidate head with probability
    `mix_p` whatever the ambiguity; `hyperbolic` the argmax of Fedus et al.'s hyperbolic Q;
    `perturb` Q, except that with probability `perturb_p` a greedy step takes a uniformly
    random action other than argmax Q (the short heads only learn: a control for deviating
    from Q as often as a selector does, without its information)."""
    mix_p: float = 0.1
    """`acting=mix`: probability that the candidate short head acts, in [0, 1]."""
    perturb_p: float = 0.1
    """`acting=perturb`: probability that a greedy step takes another action than argmax Q,
    in [0, 1]."""
    hyperbolic_k: float = 0.1
    """`acting=hyperbolic`: the k of the hyperbolic discount 1/(1 + k t), > 0 (Fedus et al.'s
    0.1)."""
    dueling: bool = False
    """Dueling heads: a value and a mean-subtracted advantage stream per head."""
    n_step: int = 1
    """n-step returns, each head with its own discount (γᵢⁿ bootstrap). >= 1."""
    per: bool = False
    """Proportional prioritized replay (Schaul et al. 2016), new transitions at the max priority."""
    per_alpha: float = 0.6
    """`per`: priority exponent α (0: uniform). >= 0."""
    per_beta: float = 0.4
    """`per`: importance-weight exponent β at the start, annealed linearly to 1, in [0, 1]."""
    per_priority: Priority = "long"
    """`per`: whose |TD error| sets a transition's priority: `long` (Q's), `max` or `mean` over
    the heads (with `distributional`, each head's own loss stands for its |TD error|)."""
    distributional: Distributional = "none"
    """Each head a return distribution: `c51` (Bellemare et al. 2017: `atoms` probabilities on
    a fixed support, the categorical projection, cross-entropy) or `qr` (Dabney et al. 2018:
    `quantiles` quantile values, quantile Huber loss with κ = 1); each head's own discount in
    its target, and every acting rule reads each head's expected Q. `none`: scalar Q."""
    atoms: int = 51
    """`c51`: atoms of each head's support (Bellemare et al.'s 51). >= 2."""
    v_min: float = -10.0
    """`c51`: the long head's lowest atom (Bellemare et al.'s −10); a short head's support is
    scaled to its horizon (docs/decisions.md). < v_max."""
    v_max: float = 10.0
    """`c51`: the long head's highest atom (Bellemare et al.'s 10). > v_min."""
    quantiles: int = 51
    """`qr`: quantiles of each head, >= 1: C51's output size (Dabney et al.'s 200 on Atari
    cost 15 times the loss's N² pairs; docs/decisions.md)."""
    noisy: bool = False
    """Factorised Gaussian noisy linear layers (Fortunato et al. 2018, σ₀ = `noisy_sigma0`)
    in place of every linear layer; the noise is drawn from the run's keys. ε may be 0."""
    noisy_sigma0: float = 0.5
    """`noisy`: σ₀ of the noise scales' initial value σ₀/√(fan-in) (Fortunato et al.'s 0.5).
    > 0."""
    gamma_schedule: GammaSchedule = "none"
    """The long head's discount over training: `none` (always `gamma`) or `growing`
    (François-Lavet et al. 2015: from `gamma_start`, 1 − γ multiplied by `gamma_growth` every
    `gamma_every` steps, up to `gamma`); short heads keep theirs (docs/decisions.md)."""
    gamma_start: float = 0.9
    """`growing`: the long discount at step 0 (François-Lavet et al.'s 0.9), in (0, gamma]
    and above every short discount."""
    gamma_growth: float = 0.98
    """`growing`: the factor on 1 − γ at each growth (François-Lavet et al.'s 0.98), in
    (0, 1)."""
    gamma_every: int = 1_000
    """`growing`: environment steps between growths (their epoch, here a step count;
    docs/decisions.md). >= 1."""

    hidden: tuple[int, ...] = (120, 84)
    """Hidden layer sizes of the ReLU MLP. Each >= 1."""
    lr: float = 1e-4
    """Adam learning rate. > 0."""
    loss: Loss = "mse"
    """TD loss: `mse` (the paper's squared TD error) or `huber`."""
    huber_delta: float = 1.0
    """Huber loss threshold (loss=huber only). > 0."""
    double_q: bool = False
    """Double DQN targets (argmax by the online network, value by the target network)."""

    buffer_size: int = 10_000
    """Replay memory capacity, in transitions (uniform sampling). >= batch_size."""
    batch_size: int = 32
    """Minibatch size of each gradient step. >= 1."""
    learning_starts: int = 1_000
    """Environment steps before the first gradient step. >= batch_size."""
    train_every: int = 1
    """One gradient step every `train_every` environment steps. >= 1."""
    target_update_every: int = 500
    """Hard copy of the online networks into the target networks every C steps. >= 1."""
    truncation_is_termination: bool = False
    """Paper-literal time-limit semantics: a truncation is stored as a termination, so the TD
    target does not bootstrap through a time limit, as the paper's Algorithm 2 and PureJaxRL
    do (for PPO and PQN: GAE and the λ-returns stop at the limit, as PureJaxRL's `ppo.py` and
    purejaxql's `pqn.py` on gymnax do); off by default (docs/decisions.md: a time limit is a
    truncation)."""

    eps_start: float = 1.0
    """Initial ε of ε-greedy exploration, in [0, 1]."""
    eps_end: float = 0.05
    """Final ε, in [0, eps_start]."""
    exploration_fraction: float = 0.5
    """Fraction of `steps` over which ε falls linearly from eps_start to eps_end, in (0, 1]."""

    eval_every: int = 5_000
    """Greedy evaluation (ε = 0, NPV keeps its selector) every this many steps. >= 1."""
    eval_episodes: int = 10
    """Greedy evaluation episodes per seed at each evaluation. >= 1."""
    log_every: int = 1_000
    """Training metrics (losses, TD-target variances) are averaged over bins of this many steps."""
    on_divergence: OnDivergence = "stop"
    """A non-finite loss, Q-mean or TD-target variance: `stop` the run with an error naming
    the seed, step and metric, or `warn` (one line), finish it and record it in summary.json."""
    checkpoint_every: int = 0
    """`npvdqn train` saves the whole training state in OUT/checkpoint every this many steps
    and always at the end; 0: only at the end. 0 or a multiple of `eval_every`."""

    ppo_lr: float = 2.5e-4
    """PPO: Adam's learning rate (PureJaxRL's CartPole `LR` 2.5e-4), > 0; Adam's ε is 1e-5, as
    there."""
    ppo_anneal_lr: bool = True
    """PPO: the rate falls linearly to 0 over the run's updates (PureJaxRL's `ANNEAL_LR` True)."""
    ppo_hidden: tuple[int, ...] = (64, 64)
    """PPO: hidden layer sizes of the actor's and of the critic's MLP (PureJaxRL's (64, 64));
    each >= 1."""
    ppo_activation: Activation = "tanh"
    """PPO: the MLPs' activation, `tanh` or `relu` (PureJaxRL's `ACTIVATION` tanh)."""
    ppo_num_envs: int = 4
    """PPO: environments per seed, stepped together in the compiled program (PureJaxRL's
    `NUM_ENVS` 4); `steps` and `eval_every` count all their transitions, so `eval_every` must
    be a multiple of it. >= 1."""
    ppo_num_steps: int = 128
    """PPO: steps of each environment per rollout (PureJaxRL's `NUM_STEPS` 128); an update
    every `ppo_num_envs * ppo_num_steps` transitions. >= 1."""
    ppo_epochs: int = 4
    """PPO: passes over each rollout (PureJaxRL's `UPDATE_EPOCHS` 4). >= 1."""
    ppo_minibatches: int = 4
    """PPO: minibatches per pass (PureJaxRL's `NUM_MINIBATCHES` 4); must divide
    `ppo_num_envs * ppo_num_steps`. >= 1."""
    ppo_gae_lambda: float = 0.95
    """PPO: GAE's λ (PureJaxRL's `GAE_LAMBDA` 0.95), in [0, 1]."""
    ppo_clip_eps: float = 0.2
    """PPO: ε of the clipped objective and of the clipped value loss (PureJaxRL's `CLIP_EPS`
    0.2). > 0."""
    ppo_ent_coef: float = 0.01
    """PPO: weight of the entropy bonus (PureJaxRL's `ENT_COEF` 0.01). >= 0."""
    ppo_vf_coef: float = 0.5
    """PPO: weight of the value loss (PureJaxRL's `VF_COEF` 0.5), each critic head's. >= 0."""
    ppo_max_grad_norm: float = 0.5
    """PPO: the gradient's global norm is clipped to this (PureJaxRL's `MAX_GRAD_NORM` 0.5). > 0."""

    pqn_lr: float = 1e-4
    """PQN: RAdam's learning rate (purejaxql's CartPole `LR` 1e-4), > 0."""
    pqn_lr_decay: bool = True
    """PQN: the rate falls linearly to 1e-20 over the run's gradient steps (purejaxql's
    `LR_LINEAR_DECAY` True)."""
    pqn_hidden: tuple[int, ...] = (256, 256)
    """PQN: the Q-network's hidden layers, each Dense, LayerNorm, ReLU (purejaxql's
    `HIDDEN_SIZE` 256, `NUM_LAYERS` 2); each >= 1."""
    pqn_num_envs: int = 32
    """PQN: environments per seed, stepped together (purejaxql's `NUM_ENVS` 32); `steps` and
    `eval_every` count all their transitions, so `eval_every` must be a multiple of it. >= 1."""
    pqn_num_steps: int = 64
    """PQN: steps of each environment per rollout (purejaxql's `NUM_STEPS` 64); an update every
    `pqn_num_envs * pqn_num_steps` transitions. >= 1."""
    pqn_epochs: int = 4
    """PQN: passes over each rollout (purejaxql's `NUM_EPOCHS` 4). >= 1."""
    pqn_minibatches: int = 16
    """PQN: minibatches per pass (purejaxql's `NUM_MINIBATCHES` 16); must divide
    `pqn_num_envs * pqn_num_steps`. >= 1."""
    pqn_lambda: float = 0.95
    """PQN: λ of the λ-returns (purejaxql's `LAMBDA` 0.95), in [0, 1]; 0 is one-step
    Q-learning's target."""
    pqn_max_grad_norm: float = 10.0
    """PQN: the gradient's global norm is clipped to this, each head's own in the `separate`
    layout (purejaxql's `MAX_GRAD_NORM` 10). > 0."""
    pqn_reward_scale: float = 0.1
    """PQN: rewards are multiplied by this for learning only; returns are reported unscaled
    (purejaxql's `REW_SCALE` 0.1). > 0."""
    pqn_eps_start: float = 1.0
    """PQN: ε of ε-greedy acting at the first update (purejaxql's `EPS_START` 1), in [0, 1]."""
    pqn_eps_end: float = 0.2
    """PQN: ε after the decay (purejaxql's `EPS_FINISH` 0.2), in [0, 1]."""
    pqn_eps_decay: float = 0.2
    """PQN: the share of the run's updates over which ε falls linearly from `pqn_eps_start` to
    `pqn_eps_end` (purejaxql's `EPS_DECAY` 0.2), in [0, 1]."""

    grid_half_width: int = 3
    """Gridworld: half-width of the grid (positions in [-w, w]²). >= 1."""
    grid_goals: int = 20
    """Gridworld: goals to collect before the episode terminates. >= 1."""
    grid_max_steps: int = 1_000
    """Gridworld: step limit (a truncation). >= 1."""

    # ---- derived values ----
    @property
    def num_horizons(self) -> int:
        """1 for DQN (Q only), 1 + the short discounts' number for NPV-DQN (2 in the paper)."""
        return 1 + len(self.gamma_short) if self.algo in SHORT_HORIZON_ALGOS else 1

    @property
    def is_ppo(self) -> bool:
        """An actor-critic run (`ppo`, `npv-ppo`): the rollout runner, not replay."""
        return self.algo in PPO_ALGOS

    @property
    def is_pqn(self) -> bool:
        """A PQN run (`pqn`, `npv-pqn`): the rollout runner, not replay."""
        return self.algo in PQN_ALGOS

    @property
    def on_rollouts(self) -> bool:
        """Whether the run learns from rollouts of many environments (PPO, PQN), not replay."""
        return self.is_ppo or self.is_pqn

    @property
    def pqn_batch(self) -> int:
        """PQN: transitions per rollout, all of a seed's environments together."""
        return self.pqn_num_envs * self.pqn_num_steps

    @property
    def pqn_updates(self) -> int:
        """PQN: rollouts learnt from in the run (purejaxql's `NUM_UPDATES`: a last rollout cut
        short by the run's end is not learnt from)."""
        return self.steps // self.pqn_batch

    @property
    def ppo_batch(self) -> int:
        """PPO: transitions per rollout, all of a seed's environments together."""
        return self.ppo_num_envs * self.ppo_num_steps

    @property
    def ppo_updates(self) -> int:
        """PPO: rollouts learnt from in the run (PureJaxRL's `NUM_UPDATES`: a last rollout cut
        short by the run's end is not learnt from)."""
        return self.steps // self.ppo_batch

    @property
    def gammas(self) -> tuple[float, ...]:
        """The discount of each Q-function, long horizon first."""
        return (self.gamma, *self.gamma_short)[: self.num_horizons]

    @property
    def on_host(self) -> bool:
        """Whether the environment steps on the host, outside the compiled program (a
        `gymnasium:` one; see npvdqn.runners.host)."""
        return self.env.startswith(GYMNASIUM_PREFIX)

    @property
    def grid_params(self) -> PatrolGridParams:
        """The gridworld's parameters from the grid_* fields (its env when env="gridworld",
        and the reference returns of the analysis)."""
        return PatrolGridParams(half_width=self.grid_half_width, num_goals=self.grid_goals,
                                max_steps=self.grid_max_steps)

    @property
    def num_evals(self) -> int:
        return self.steps // self.eval_every

    @property
    def exploration_steps(self) -> int:
        return max(1, int(self.exploration_fraction * self.steps))

    @property
    def seed_list(self) -> list[int]:
        return list(range(self.seed, self.seed + self.seeds))

    # ---- validation and serialisation ----
    def __post_init__(self) -> None:
        # One spelling of the short discounts: a single number (the paper's one head, and
        # every config.json written before N heads) is the tuple of that one number.
        if isinstance(self.gamma_short, int | float) and not isinstance(self.gamma_short, bool):
            object.__setattr__(self, "gamma_short", (self.gamma_short,))
        elif isinstance(self.gamma_short, list):
            object.__setattr__(self, "gamma_short", tuple(self.gamma_short))
        validate(self)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    @classmethod
    def from_dict(cls, data: dict) -> Config:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(unknown[0], data[unknown[0]],
                              f"unknown field; known: {sorted(known)}")
        data = dict(data)
        for name in ("hidden", "ppo_hidden", "pqn_hidden"):
            if name in data:
                data[name] = tuple(data[name])
        return cls(**data)


def _choice(cfg: Config, field: str, allowed: tuple[str, ...]) -> None:
    value = getattr(cfg, field)
    if value not in allowed:
        raise ConfigError(field, value, f"allowed: {', '.join(allowed)}")


def _at_least(cfg: Config, field: str, low: int, why: str = "") -> None:
    value = getattr(cfg, field)
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ConfigError(field, value, f"must be an integer >= {low}{why}")


def _at_most(cfg: Config, field: str, high: int, why: str) -> None:
    value = getattr(cfg, field)
    if value > high:
        raise ConfigError(field, value, f"must be <= {high:,}{why}")


def _in_range(cfg: Config, field: str, low: float, high: float, *, low_open: bool,
              high_open: bool) -> None:
    value = getattr(cfg, field)
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    if ok:
        ok = (value > low if low_open else value >= low) and (
            value < high if high_open else value <= high)
    if not ok:
        lo, hi = "(" if low_open else "[", ")" if high_open else "]"
        raise ConfigError(field, value, f"must be in {lo}{low}, {high}{hi}")


def _short_discounts(cfg: Config) -> None:
    """One or more, each in (0, gamma), strictly decreasing."""
    values = cfg.gamma_short
    ok = isinstance(values, tuple) and len(values) >= 1 and all(
        isinstance(g, int | float) and not isinstance(g, bool) and 0.0 < g < cfg.gamma
        for g in values)
    if not ok:
        shown = values[0] if isinstance(values, tuple) and len(values) == 1 else values
        raise ConfigError("gamma_short", shown,
                          f"must be one or more numbers, each in (0.0, {cfg.gamma})")
    if any(a <= b for a, b in zip(values, values[1:], strict=False)):
        raise ConfigError("gamma_short", values, "must be strictly decreasing (0.9 0.7, not "
                          "0.7 0.9)")


def _family(cfg: Config) -> None:
    """The distributional heads, noisy layers and discount schedule."""
    _choice(cfg, "distributional", DISTRIBUTIONALS)
    _at_least(cfg, "atoms", 2)
    _in_range(cfg, "v_min", -float("inf"), float("inf"), low_open=True, high_open=True)
    _in_range(cfg, "v_max", cfg.v_min, float("inf"), low_open=True, high_open=True)
    _at_least(cfg, "quantiles", 1)
    if cfg.distributional != "none" and cfg.loss != "mse":
        raise ConfigError("loss", cfg.loss, f"must be left at mse with distributional="
                          f"{cfg.distributional}: its heads learn by their own loss "
                          "(cross-entropy for c51, quantile Huber with κ = 1 for qr)")
    if cfg.distributional == "c51" and cfg.num_horizons > 1 and cfg.gamma == 1.0:
        raise ConfigError("gamma", cfg.gamma, "must be < 1 with distributional=c51 and short "
                          "heads: a short head's support is the long one's scaled by "
                          "(1 - gamma)/(1 - gamma_short)")
    _in_range(cfg, "noisy_sigma0", 0.0, float("inf"), low_open=True, high_open=True)
    _choice(cfg, "gamma_schedule", GAMMA_SCHEDULES)
    _in_range(cfg, "gamma_growth", 0.0, 1.0, low_open=True, high_open=True)
    _at_least(cfg, "gamma_every", 1)
    _at_most(cfg, "gamma_every", INT32_MAX, " (the compiled program's int32 counters)")
    if cfg.gamma_schedule == "growing":
        _in_range(cfg, "gamma_start", max(cfg.gammas[1:], default=0.0), 1.0, low_open=True,
                  high_open=False)
        if cfg.gamma_start > cfg.gamma:
            raise ConfigError("gamma_start", cfg.gamma_start, f"must be <= gamma={cfg.gamma}: "
                              "the growing discount ends at gamma, below its start")


def validate(cfg: Config) -> None:
    """Raise ConfigError on the first field that is out of range."""
    check_env_name(cfg.env)
    _choice(cfg, "algo", ALGOS)
    _choice(cfg, "rule", RULES)
    _choice(cfg, "ambiguity", AMBIGUITIES)
    _choice(cfg, "layout", LAYOUTS)
    _choice(cfg, "loss", LOSSES)
    _at_least(cfg, "seeds", 1)
    _at_least(cfg, "seed", 0)
    _in_range(cfg, "gamma", 0.0, 1.0, low_open=True, high_open=False)
    _short_discounts(cfg)
    _choice(cfg, "acting", ACTINGS)
    if cfg.acting != "npv" and cfg.algo not in SHORT_HORIZON_ALGOS:
        raise ConfigError("acting", cfg.acting, "needs algo=npv, npv-ppo or npv-pqn "
                          "(short-horizon heads)")
    if cfg.acting == "hyperbolic" and cfg.num_horizons < 2:
        raise ConfigError("acting", cfg.acting, "needs at least two heads (algo=npv)")
    _in_range(cfg, "mix_p", 0.0, 1.0, low_open=False, high_open=False)
    _in_range(cfg, "perturb_p", 0.0, 1.0, low_open=False, high_open=False)
    _in_range(cfg, "hyperbolic_k", 0.0, float("inf"), low_open=True, high_open=True)
    _at_least(cfg, "n_step", 1)
    _in_range(cfg, "per_alpha", 0.0, float("inf"), low_open=False, high_open=True)
    _in_range(cfg, "per_beta", 0.0, 1.0, low_open=False, high_open=False)
    _choice(cfg, "per_priority", PRIORITIES)
    _family(cfg)
    _in_range(cfg, "k", 0.0, float("inf"), low_open=True, high_open=True)
    _in_range(cfg, "tau", 0.0, float("inf"), low_open=True, high_open=True)
    _in_range(cfg, "lr", 0.0, float("inf"), low_open=True, high_open=True)
    _in_range(cfg, "huber_delta", 0.0, float("inf"), low_open=True, high_open=True)
    if not cfg.hidden or any(isinstance(h, bool) or not isinstance(h, int) or h < 1
                             for h in cfg.hidden):
        raise ConfigError("hidden", cfg.hidden, "must be one or more integers >= 1")
    _at_least(cfg, "batch_size", 1)
    _at_least(cfg, "buffer_size", cfg.batch_size, " (batch_size)")
    _at_least(cfg, "learning_starts", cfg.batch_size, " (batch_size)")
    _at_least(cfg, "train_every", 1)
    _at_least(cfg, "target_update_every", 1)
    _in_range(cfg, "eps_start", 0.0, 1.0, low_open=False, high_open=False)
    _in_range(cfg, "eps_end", 0.0, cfg.eps_start, low_open=False, high_open=False)
    _in_range(cfg, "exploration_fraction", 0.0, 1.0, low_open=True, high_open=False)
    _at_least(cfg, "eval_every", 1)
    _at_least(cfg, "envs_per_seed", 1)
    if cfg.envs_per_seed > 1 and not cfg.on_host:
        raise ConfigError("envs_per_seed", cfg.envs_per_seed,
                          f"must be 1 for env={cfg.env!r}: several environments per seed are "
                          "for gymnasium: envs (compiled envs batch the seeds instead)")
    if cfg.eval_every % cfg.envs_per_seed:
        raise ConfigError("eval_every", cfg.eval_every,
                          f"must be a multiple of envs_per_seed={cfg.envs_per_seed}")
    _at_least(cfg, "eval_episodes", 1)
    _at_least(cfg, "log_every", 1)
    _choice(cfg, "on_divergence", ON_DIVERGENCE)
    _at_least(cfg, "checkpoint_every", 0)
    if cfg.checkpoint_every % cfg.eval_every:
        raise ConfigError("checkpoint_every", cfg.checkpoint_every,
                          f"must be 0 or a multiple of eval_every={cfg.eval_every}")
    # PPO and PQN learn from their first rollout on (_validate_ppo, _validate_pqn), DQN after
    # learning_starts.
    _at_least(cfg, "steps", 1 if cfg.on_rollouts else cfg.learning_starts + 1,
              "" if cfg.on_rollouts else " (learning_starts + 1)")
    if cfg.steps % cfg.eval_every:
        raise ConfigError("steps", cfg.steps, f"must be a multiple of eval_every={cfg.eval_every}")
    _validate_ppo(cfg)
    _validate_pqn(cfg)
    _at_least(cfg, "grid_half_width", 1)
    _at_least(cfg, "grid_goals", 1)
    _at_least(cfg, "grid_max_steps", 1)
    for field in ("steps", "buffer_size", "batch_size", "learning_starts", "train_every",
                  "target_update_every", "eval_every", "eval_episodes", "log_every",
                  "checkpoint_every", "grid_max_steps", "seed", "seeds"):
        _at_most(cfg, field, INT32_MAX, " (the compiled program's int32 counters)")
    if cfg.seed + cfg.seeds - 1 > INT32_MAX:
        raise ConfigError("seeds", cfg.seeds, f"must be <= {INT32_MAX - cfg.seed + 1:,} with "
                          f"seed={cfg.seed:,}: the last seed, seed + seeds - 1, must be <= "
                          f"{INT32_MAX:,} (the seed keys' int32)")


def used_fields(cfg: Config) -> tuple[str, ...]:
    """The fields that mean something for `cfg`'s algo, in field order (a report lists these):
    a rollout learner's without the replay learners' own (PPO: `DQN_ONLY`, PQN:
    `PQN_REFUSED`), and none of another member's `ppo_*` or `pqn_*` block."""
    unused = set(DQN_ONLY if cfg.is_ppo else PQN_REFUSED if cfg.is_pqn else ())
    names = [f.name for f in dataclasses.fields(cfg)]
    unused |= {n for n in names if (n.startswith("ppo_") and not cfg.is_ppo)
               or (n.startswith("pqn_") and not cfg.is_pqn)}
    return tuple(n for n in names if n not in unused)


def _rollout_member(cfg: Config, prefix: str, *, algos: tuple[str, str], refused: tuple[str, ...],
                    heads: str) -> bool:
    """What PPO's and PQN's blocks check alike: a `prefix` field set away from its default
    for another algo is refused, as are, for this member, the replay learners' `refused`
    fields, short discounts for its one-head algo, a host env, and a bad learning rate,
    network, rollout or minibatch count. True when `cfg` is this member (its own checks
    follow)."""
    defaults = Config.__dataclass_fields__
    one_head, with_heads = algos
    if cfg.algo not in algos:
        for field in (f for f in defaults if f.startswith(prefix)):
            if getattr(cfg, field) != defaults[field].default:
                raise ConfigError(field, getattr(cfg, field), f"is for algo={one_head} or "
                                  f"{with_heads}, not algo={cfg.algo}")
        return False
    name = one_head.upper()
    for field in refused:
        if getattr(cfg, field) != defaults[field].default:
            raise ConfigError(field, getattr(cfg, field), f"is for algo=dqn or npv, not "
                              f"algo={cfg.algo} ({name}'s own fields are the {prefix}* ones)")
    if cfg.algo == one_head and cfg.gamma_short != defaults["gamma_short"].default:
        raise ConfigError("gamma_short", cfg.gamma_short, f"is for algo={with_heads} ({heads} "
                          f"per discount), not algo={one_head} (one, gamma's)")
    if cfg.on_host:
        raise ConfigError("env", cfg.env, f"{name} runs compiled environments only (cartpole, "
                          "gridworld, gymnax:ID, toytext:ID), not gymnasium: ones")
    _in_range(cfg, prefix + "lr", 0.0, float("inf"), low_open=True, high_open=True)
    hidden = getattr(cfg, prefix + "hidden")
    if not hidden or any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in hidden):
        raise ConfigError(prefix + "hidden", hidden, "must be one or more integers >= 1")
    for field in ("num_envs", "num_steps", "epochs", "minibatches"):
        _at_least(cfg, prefix + field, 1)
        _at_most(cfg, prefix + field, INT32_MAX, " (the compiled program's int32 counters)")
    envs, minibatches = getattr(cfg, prefix + "num_envs"), getattr(cfg, prefix + "minibatches")
    batch = envs * getattr(cfg, prefix + "num_steps")
    if batch % minibatches:
        raise ConfigError(prefix + "minibatches", minibatches,
                          f"must divide {prefix}num_envs * {prefix}num_steps = {batch:,}")
    if cfg.eval_every % envs:
        dividing = [n for n in range(envs, min(cfg.steps, 10**7) + 1, envs) if cfg.steps % n == 0]
        fitting = sorted(sorted(dividing, key=lambda n: abs(n - cfg.eval_every))[:2])
        hint = (f" (e.g. {' or '.join(f'{n:,}' for n in fitting)}, which divide "
                f"steps={cfg.steps:,})" if fitting else "")
        raise ConfigError("eval_every", cfg.eval_every,
                          f"must be a multiple of {prefix}num_envs={envs}{hint}")
    if cfg.steps < batch:
        raise ConfigError("steps", cfg.steps, f"must be >= {prefix}num_envs * {prefix}num_steps "
                          f"= {batch:,} (one rollout)")
    return True


def _validate_ppo(cfg: Config) -> None:
    """PPO's fields (`_rollout_member`'s checks, then its own)."""
    if not _rollout_member(cfg, "ppo_", algos=PPO_ALGOS, refused=DQN_ONLY, heads="a critic"):
        return
    _choice(cfg, "acting", PPO_ACTINGS)
    if cfg.ambiguity != "range":
        raise ConfigError("ambiguity", cfg.ambiguity, "PPO's selector reads log-probabilities, "
                          "not values in reward units: allowed: range")
    _choice(cfg, "ppo_activation", ACTIVATIONS)
    _in_range(cfg, "ppo_gae_lambda", 0.0, 1.0, low_open=False, high_open=False)
    _in_range(cfg, "ppo_clip_eps", 0.0, float("inf"), low_open=True, high_open=True)
    _in_range(cfg, "ppo_ent_coef", 0.0, float("inf"), low_open=False, high_open=True)
    _in_range(cfg, "ppo_vf_coef", 0.0, float("inf"), low_open=False, high_open=True)
    _in_range(cfg, "ppo_max_grad_norm", 0.0, float("inf"), low_open=True, high_open=True)


PQN_REFUSED = tuple(f for f in DQN_ONLY if f != "hyperbolic_k")
"""The DQN fields that mean nothing for PQN (replay, target networks, DQN's ε schedule, the
Q-network's own size and rate): PQN's own are the pqn_* ones; `hyperbolic_k` is kept, since
PQN's heads are Q-values and `acting=hyperbolic` reads them as NPV-DQN's."""


def _validate_pqn(cfg: Config) -> None:
    """PQN's fields (`_rollout_member`'s checks, then its own)."""
    if not _rollout_member(cfg, "pqn_", algos=PQN_ALGOS, refused=PQN_REFUSED, heads="a Q-head"):
        return
    _in_range(cfg, "pqn_lambda", 0.0, 1.0, low_open=False, high_open=False)
    _in_range(cfg, "pqn_max_grad_norm", 0.0, float("inf"), low_open=True, high_open=True)
    _in_range(cfg, "pqn_reward_scale", 0.0, float("inf"), low_open=True, high_open=True)
    for field in ("pqn_eps_start", "pqn_eps_end", "pqn_eps_decay"):
        _in_range(cfg, field, 0.0, 1.0, low_open=False, high_open=False)
