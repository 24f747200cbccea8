"""The paper's experiments as named sets of runs, and the studies' suites, agents and cell
configs, in one place, and where they live on disk.

Each experiment maps run names to Configs with the paper's settings (the Config defaults:
100,000 steps, 10 seeds). `quick` shrinks a Config to a smoke-test budget that keeps the
algorithm and the real 7×7 grid. A reproduction stores run `r` of experiment `e` in `OUT/e/r/`;
`read_experiments` loads every finished run back, without training anything.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from npvdqn.config import Config
from npvdqn.envs.gridworld import discounted_optimal_return as _gridworld_discounted
from npvdqn.envs.gridworld import optimal_return as _gridworld_optimum
from npvdqn.envs.toytext import optimal_return as _toytext_best
from npvdqn.io.folders import is_complete, read_run
from npvdqn.io.tables import RunResult

MANIFEST = "reproduce.json"
"""The reproduction's record in OUT: quick or full, provenance, wall times."""
STUDY_MANIFEST = "study.json"
"""A study's record in OUT (`npvdqn study`): suite, cells, provenance, wall times."""
NORMALISATION = "normalisation.json"
"""A study's random and best score of each environment in OUT (the normalisation's two ends)."""


@dataclass(frozen=True)
class Experiment:
    """Named runs that answer one of the paper's figures or questions together."""

    name: str
    description: str
    runs: dict[str, Config]


def _npv(env: str, **fields) -> Config:
    return Config(env=env, algo="npv", **fields)


EXPERIMENTS: dict[str, Experiment] = {
    "cartpole": Experiment(
        "cartpole", "Figure 4: CartPole, DQN against NPV-DQN (γ' = 0.7, paper rule, range)",
        {"dqn": Config(env="cartpole", algo="dqn"),
         "npv": _npv("cartpole", gamma_short=0.7, rule="paper", ambiguity="range")}),
    "gridworld": Experiment(
        "gridworld", "Figures 5–6: patrol gridworld, DQN against NPV-DQN γ' = 0.7 and 0.8",
        {"dqn": Config(env="gridworld", algo="dqn"),
         "npv-0.7": _npv("gridworld", gamma_short=0.7, rule="paper", ambiguity="range"),
         "npv-0.8": _npv("gridworld", gamma_short=0.8, rule="paper", ambiguity="range")}),
    "cartpole-literal": Experiment(
        "cartpole-literal", "Figure 4 again with the paper-literal time limit: a truncation "
        "is stored as a termination (Algorithm 2, PureJaxRL), DQN against NPV-DQN γ' = 0.7",
        {"dqn": Config(env="cartpole", algo="dqn", truncation_is_termination=True),
         "npv": _npv("cartpole", gamma_short=0.7, rule="paper", ambiguity="range",
                     truncation_is_termination=True)}),
    "selectors": Experiment(
        "selectors", "The alternative selectors of docs/decisions.md (γ' = 0.7) on both test beds",
        {f"{env}-{variant}": _npv(env, gamma_short=0.7, **fields)
         for env in ("cartpole", "gridworld")
         for variant, fields in (("intent", {"rule": "intent", "ambiguity": "range"}),
                                 ("gap", {"rule": "paper", "ambiguity": "gap"}),
                                 ("intent-gap", {"rule": "intent", "ambiguity": "gap"}))}),
}


QUICK_STEPS = 4_000
"""`npvdqn reproduce --quick`: steps per seed."""
QUICK_STUDY_STEPS = 2_000
"""`npvdqn study --quick` (either study): steps per seed."""
QUICK_SMOKE = dict(seeds=2, eval_episodes=2, grid_max_steps=100)
"""What every quick budget shrinks alike: 2 seeds, evaluations of 2 episodes, gridworld
episodes cut at 100 steps (the grid itself, 7×7, 20 goals, is kept)."""


def smoke(config: Config, steps: int) -> Config:
    """A smoke-test budget of `steps`: `QUICK_SMOKE`, learning from step 500, two
    evaluations."""
    return dataclasses.replace(config, steps=steps, learning_starts=500, eval_every=steps // 2,
                               log_every=500, **QUICK_SMOKE)


def quick(config: Config) -> Config:
    """`npvdqn reproduce --quick`: the smoke budget at `QUICK_STEPS`; every preset then
    trains end to end in seconds."""
    return smoke(config, QUICK_STEPS)


def experiment_runs(experiment: Experiment, *, is_quick: bool) -> dict[str, Config]:
    """The experiment's run configs, shrunk by `quick` when asked."""
    return {name: quick(c) if is_quick else c for name, c in experiment.runs.items()}


def run_dir(out: Path, experiment: str, run: str) -> Path:
    return Path(out) / experiment / run


def read_experiments(out: Path) -> dict[str, dict[str, RunResult]]:
    """Every finished run under `out`, by experiment then run name (presets' order)."""
    found: dict[str, dict[str, RunResult]] = {}
    for name, experiment in EXPERIMENTS.items():
        runs = {run: read_run(run_dir(out, name, run)) for run in experiment.runs
                if is_complete(run_dir(out, name, run))}
        if runs:
            found[name] = runs
    return found


def read_manifest(out: Path) -> dict | None:
    """OUT/reproduce.json, or None if this folder was not written by `reproduce`."""
    path = Path(out) / MANIFEST
    return json.loads(path.read_text()) if path.is_file() else None


# ---- the study (`npvdqn study`): a suite of environments × agents, 10 seeds a cell ----

@dataclass(frozen=True)
class SuiteEnv:
    """One environment of a study suite: its budget and the two ends of its normalised score.

    A score s is normalised as (s − random) / (best − random): 0 is the uniform random policy
    (measured by `npvdqn study` over RANDOM_EPISODES episodes, stored in the study's
    normalisation.json), 1 the best score known or computed (`best`, with `best_source`).
    """

    name: str
    """The study's label and folder name."""
    env: str
    """Config.env."""
    steps: int
    """Environment steps per seed, the same for every agent."""
    best: float
    best_source: str
    why: str
    """What the environment asks of an agent, and what a short-horizon selector should do."""
    fields: tuple[tuple[str, object], ...] = ()
    """Config fields this environment needs, the same for every agent."""
    score: str = "return"
    """What one episode scores: `return`, or `speed` = 1 − length / `score_limit` (0 when the
    episode ran to the limit), for a task whose return is only "reached the goal or not"."""
    score_limit: int = 0
    """`speed`: the episode's step limit."""

    def episode_scores(self, returns, lengths):
        """Each episode's score (numpy arrays of its returns and lengths)."""
        if self.score == "speed":
            return 1.0 - np.asarray(lengths, dtype=float) / self.score_limit
        return np.asarray(returns)  # as measured (float32 for the core study's record)


GYMNAX_README = ("gymnax 0.0.9 README, return of the gymnax-blines PPO/ES agent (the best "
                 "listed there)")
SUITES: dict[str, tuple[SuiteEnv, ...]] = {
    "core": (
        SuiteEnv("cartpole", "cartpole", 50_000, 500.0,
                 "computed: +1 a step up to the 500-step limit",
                 "the paper's first bed; 2 actions, so eq. 10 as printed never lets Q' act"),
        SuiteEnv("gridworld", "gridworld", 50_000,
                 float(_gridworld_optimum()),
                 "computed: npvdqn.envs.gridworld.optimal_return() (backward induction)",
                 "the paper's second bed: a long patrol of 20 goals with a step cost"),
        SuiteEnv("acrobot", "gymnax:Acrobot-v1", 50_000, -80.0, GYMNAX_README,
                 "sparse −1 a step until the swing-up: a long horizon matters"),
        SuiteEnv("mountaincar", "gymnax:MountainCar-v0", 50_000, -118.0, GYMNAX_README,
                 "−1 a step, the goal behind a hill: hard exploration, a long horizon"),
        SuiteEnv("catch", "gymnax:Catch-bsuite", 10_000, 1.0,
                 "computed: every ball caught (+1 per episode)",
                 "a 9-step episode with one reward at its end: short horizons suffice"),
        SuiteEnv("deepsea", "gymnax:DeepSea-bsuite", 10_000, 0.99,
                 "computed: 8 moves right at a cost of 0.01/8 each, then +1 (size 8)",
                 "deep exploration: a myopic head sees only the cost of going right"),
        SuiteEnv("discountingchain", "gymnax:DiscountingChain-bsuite(mapping_seed=2)", 30_000,
                 1.1, "computed: the chain that pays 1.1 (mapping_seed=2: paid 10 steps "
                 "after the first action; the other four pay 1.0 after 1, 3, 30, 100)",
                 "the test of myopia: with γ = 0.99 the 1.1 paid at step 10 (0.995) beats "
                 "the 1.0 at step 1 (0.99), with γ' = 0.7 it does not (0.031 < 0.7); Q is "
                 "nearly undecided at the start, so the selector should hand the choice to "
                 "Q' and take the myopic chain: NPV should score below DQN here (H3)",
                 (("truncation_is_termination", True),)),
        SuiteEnv("umbrellachain", "gymnax:UmbrellaChain-bsuite", 20_000, 1.0,
                 "computed: +1 at the chain's end when the first action fetched the umbrella "
                 "(the ±1 noise on the way has mean 0)",
                 "credit assignment over 10 steps through noisy rewards"),
        SuiteEnv("fourrooms", "gymnax:FourRooms-misc", 30_000, 1.0,
                 "computed: +1 for reaching the goal within the 500-step limit",
                 "navigation with one sparse reward"),
    ),
    "minatar": tuple(
        SuiteEnv(game.lower(), f"gymnax:{game}-MinAtar", 1_000_000, best, GYMNAX_README,
                 "MinAtar (Young & Tian 2019) through gymnax, the 10×10×C grid flattened "
                 "for the MLP; meant for a GPU or a Ray cluster, not for this CPU")
        for game, best in (("Asterix", 15.0), ("Breakout", 28.0), ("Freeway", 58.0),
                           ("SpaceInvaders", 131.0))),
}
"""The study's suites. DiscountingChain runs with mapping_seed=2 (gymnax's default, 0, pays
1.1 on the 1-step chain, where myopic and far-sighted agents agree) and with its 100-step end
stored as a termination, as bsuite defines it (the adapter would read it as a time limit)."""


DP_BEST = ("computed: the largest expected return within the time limit (backward induction "
           "on the table, npvdqn.envs.toytext.optimal_return)")


def _core_env(name: str, *, steps: int, why: str) -> SuiteEnv:
    """The core suite's environment `name` (its env and best score) at another budget."""
    found = next(env for env in SUITES["core"] if env.name == name)
    return dataclasses.replace(found, steps=steps, why=why)


SUITES["powered"] = (
    _core_env("cartpole", steps=200_000,
              why="2 actions: balance; the printed rule cannot act, intent/gap can"),
    _core_env("acrobot", steps=200_000, why="−1 a step until the swing-up: a long horizon"),
    _core_env("mountaincar", steps=200_000,
              why="−1 a step, the goal behind a hill: hard exploration"),
    _core_env("catch", steps=20_000, why="a 9-step episode with one reward at its end"),
    SuiteEnv("gridworld", "gridworld", 100_000, float(_gridworld_discounted(0.99)),
             "computed: the γ = 0.99-optimal policy's return "
             "(npvdqn.envs.gridworld.discounted_optimal_return(0.99)); the undiscounted "
             "optimum −296.08 is not what a γ = 0.99 learner converges to",
             "the paper's patrol of 20 goals with a step cost"),
    SuiteEnv("fourrooms", "gymnax:FourRooms-misc", 100_000, 1.0,
             "an upper bound: 1 − 0/500 (no episode takes 0 steps)",
             "navigation with one sparse reward and slippery moves; scored by speed, "
             "1 − steps to the goal / 500, since a random walk reaches the goal in 46% of "
             "its 500-step episodes", score="speed", score_limit=500),
    SuiteEnv("discountingchain", "gymnax:DiscountingChain-bsuite(mapping_seed=2)", 20_000,
             1.1, "computed: the chain that pays 1.1 (10 steps after the first action)",
             "the first choice: 1.1 after 10 steps (0.995 at γ = 0.99) against 1.0 after "
             "1 step (0.99); the score is a linear map of 'chose the far chain'",
             (("truncation_is_termination", True),)),
    SuiteEnv("cliffwalking", "toytext:CliffWalking-v1", 50_000,
             _toytext_best("CliffWalking-v1"), DP_BEST,
             "−1 a step, −100 and back to the start for a step into the cliff: the shortest "
             "path runs along the cliff (the paper reads a steeper discount as risk aversion)"),
    SuiteEnv("taxi", "toytext:Taxi-v4", 200_000, _toytext_best("Taxi-v4"), DP_BEST,
             "pick up and drop off a passenger: 6 actions, −10 for a wrong pickup or drop"),
    SuiteEnv("frozenlake", "toytext:FrozenLake-v1", 100_000, _toytext_best("FrozenLake-v1"),
             DP_BEST, "slippery 4×4 ice with holes: reach the goal (+1) within 100 steps"),
    SuiteEnv("breakout", "gymnax:Breakout-MinAtar", 500_000, 28.0, GYMNAX_README,
             "MinAtar Breakout, the 10×10×4 grid flattened for the MLP"),
)
"""The second study's candidates (results/study2/PLAN.md): which of them are confirmatory is
decided by the admission rule on DQN's tuning runs."""

MAX_REWARDS: dict[str, tuple[float, bool]] = {
    "cartpole": (1.0, False),  # +1 a step
    "gridworld": (0.0, False),  # minus the distance to the goal
    "gymnax:Acrobot-v1": (0.0, False),  # −1 a step, 0 on the swing-up
    "gymnax:MountainCar-v0": (-1.0, False),  # −1 every step
    "gymnax:Catch-bsuite": (1.0, True),  # ±1 when the ball lands, 0 before
    "gymnax:DiscountingChain-bsuite(mapping_seed=2)": (1.1, True),  # one chain's payment
    "gymnax:FourRooms-misc": (1.0, True),  # +1 on reaching the goal, which ends the episode
    "toytext:CliffWalking-v1": (-1.0, False),  # −1 a step, −100 into the cliff
    "toytext:Taxi-v4": (20.0, True),  # +20 for the drop-off that ends it; −1, −10 otherwise
    "toytext:FrozenLake-v1": (1.0, True),  # +1 at the goal, which ends the episode
    **{f"gymnax:{game}-MinAtar": (1.0, False)
       for game in ("Asterix", "Breakout", "Freeway", "SpaceInvaders")},  # +1 an event
}
"""Each study environment's largest one-step reward, and whether a positive reward is paid at
most once an episode with every other reward ≤ 0 (`analysis.scores.q_bound`: the bound that
the per-environment tables' ↑ marks read). DeepSea (its noisy rewards) and UmbrellaChain (its
±1 distractors) have none here: no ↑ marks there."""


RANDOM_EPISODES = 10_000
"""Episodes of the uniform random policy that measure each environment's random score."""

MIX_P: dict[str, float] = {
    "cartpole": 0.174,
    "gridworld": 0.287,
    "acrobot": 0.204,
    "mountaincar": 0.034,
    "catch": 0.255,
    "deepsea": 0.259,
    "discountingchain": 0.245,
    "umbrellachain": 0.249,
    "fourrooms": 0.244,
}
"""`mix` agent: the probability that the short head acts on a greedy step, per environment of
the core suite: the rate at which NPV intent/gap's Q' acted on greedy steps in the pilot
(`npvdqn study --pilot --out results/study/pilot`, seeds 100–102; pilot.json there,
`short_frac_of_greedy_steps`, to 3 decimals). Set before the study ran; never changed after."""
MIX_P_DEFAULT = 0.5
"""`mix` on an environment the pilot did not measure (the minatar suite)."""


@dataclass(frozen=True)
class Agent:
    """One agent of a study: its label in the report and its Config fields."""

    label: str
    fields: dict


AGENTS: dict[str, Agent] = {
    "dqn": Agent("DQN", dict(algo="dqn")),
    "npv-paper": Agent("NPV-DQN as printed (paper, range)",
                       dict(algo="npv", gamma_short=(0.7,), rule="paper", ambiguity="range")),
    "npv": Agent("NPV-DQN (intent, gap)",
                 dict(algo="npv", gamma_short=(0.7,), rule="intent", ambiguity="gap")),
    "largest": Agent("control: Q' learns, never acts (largest)",
                     dict(algo="npv", gamma_short=(0.7,), acting="largest")),
    "mix": Agent("control: Q' acts at the pilot's rate (mix)",
                 dict(algo="npv", gamma_short=(0.7,), acting="mix")),
    "heads3": Agent("NPV-DQN, three heads (0.9, 0.7)",
                    dict(algo="npv", gamma_short=(0.9, 0.7), rule="intent", ambiguity="gap")),
    "hyperbolic": Agent("hyperbolic acting (0.9, 0.7)",
                        dict(algo="npv", gamma_short=(0.9, 0.7), acting="hyperbolic")),
}
"""The study's agents: DQN; NPV-DQN as printed (paper rule, range, γ' = 0.7); NPV intent/gap;
its auxiliary-only control (`largest`: Q' learns, never acts); its fixed-mix control (`mix`:
Q' acts with the pilot's rate whatever the ambiguity); three heads (γ' = 0.9, 0.7); Fedus et
al.'s hyperbolic acting over the same three heads. Everything else is the Config default."""

STUDY_SEEDS = 10
PILOT_SEED = 100
PILOT_SEEDS = 3
QUICK_ENVS = ("gridworld", "discountingchain")
"""`npvdqn study --quick`: every agent on these two, 2 seeds, 2,000 steps (a pipeline check)."""


def study_config(env: SuiteEnv, agent: str, *, quick: bool = False, pilot: bool = False
                 ) -> Config:
    """The Config of one study cell: the agent's fields on the environment's budget; 10
    greedy evaluations of 10 episodes per seed, train_log in 20 bins; a diverging seed is
    recorded (summary.json) and the cell finishes, since a divergence is a result here."""
    fields = dict(AGENTS[agent].fields)
    if agent == "mix":
        fields["mix_p"] = MIX_P.get(env.name, MIX_P_DEFAULT)
    steps = env.steps
    config = Config(env=env.env, steps=steps, seeds=STUDY_SEEDS, seed=0,
                    eval_every=steps // 10, eval_episodes=10, log_every=steps // 20,
                    on_divergence="warn", **dict(env.fields), **fields)
    if pilot:
        config = dataclasses.replace(config, seeds=PILOT_SEEDS, seed=PILOT_SEED)
    return smoke(config, QUICK_STUDY_STEPS) if quick else config


# ---- the second study (`npvdqn study --suite powered`, results/study2/PLAN.md) ----

_SHORT = dict(algo="npv", layout="shared")
POWERED_AGENTS: dict[str, Agent] = {
    "dqn": Agent("DQN", dict(algo="dqn")),
    "npv": Agent("NPV-DQN (intent, gap, γ' 0.7)",
                 dict(_SHORT, gamma_short=(0.7,), rule="intent", ambiguity="gap")),
    "largest": Agent("control: Q' learns, never acts (largest)",
                     dict(_SHORT, gamma_short=(0.7,), acting="largest")),
    "mix": Agent("control: Q' acts at NPV's rate (mix)",
                 dict(_SHORT, gamma_short=(0.7,), acting="mix")),
    "perturb": Agent("control: random deviation at NPV's rate (perturb)",
                     dict(_SHORT, gamma_short=(0.7,), acting="perturb")),
    "npv-0.5": Agent("NPV-DQN, γ' 0.5",
                     dict(_SHORT, gamma_short=(0.5,), rule="intent", ambiguity="gap")),
    "npv-0.9": Agent("NPV-DQN, γ' 0.9",
                     dict(_SHORT, gamma_short=(0.9,), rule="intent", ambiguity="gap")),
}
"""The second study's agents; every one with a short head on the shared layout."""

START_SETTINGS: dict = dict(lr=2.5e-4, buffer_size=10_000, batch_size=128, train_every=10,
                            target_update_every=500, eps_start=1.0, eps_end=0.05,
                            exploration_fraction=0.5, hidden=(120, 84), loss="mse", gamma=0.99)
"""DQN's start configuration on every environment: CleanRL's dqn.py defaults."""
GRID: tuple[dict, ...] = tuple(dict(lr=lr, train_every=every, loss=loss)
                               for lr in (2.5e-4, 1e-3) for every in (1, 4)
                               for loss in ("mse", "huber"))
"""The pre-declared grid, tried only where the start configuration fails the admission rule."""
BUDGETS = (10_000, 20_000, 50_000, 100_000, 200_000)
"""Shorter budgets tried where the start configuration fails the rule by its auc alone
(results/study2/PLAN.md, dated section of 2026-12-15), largest first."""
ADMIT_FINAL, ADMIT_AUC = 0.5, 0.9
"""Admission: DQN's mean normalised final score >= 0.5 and its auc <= 0.9 (tuning seeds)."""
TUNING_SEED, TUNING_SEEDS = 1000, 5
POWERED_PILOT_SEED, POWERED_PILOT_SEEDS = 2000, 5
SEEDS_MIN, SEEDS_MAX, EXPLORATORY_SEEDS = 10, 40, 10
"""The power analysis picks N in [SEEDS_MIN, SEEDS_MAX]; non-admitted environments get 10."""
EVAL_EPISODES = 30
POWERED_QUICK_ENVS = ("catch", "cliffwalking")


def powered_config(env: SuiteEnv, agent: str, settings: dict, *, seed: int, seeds: int,
                   rates: dict | None = None, quick: bool = False) -> Config:
    """One run of the second study: the environment's frozen DQN settings (`settings`: the
    start configuration, or a grid point or a shorter budget, `steps`, over it; a quick study
    keeps `QUICK_STUDY_STEPS`), the agent's fields, the controls' rates
    from the pilot (`rates`: p_mix, p_perturb), ten evaluations of 30 episodes."""
    fields = dict(POWERED_AGENTS[agent].fields)
    if agent in ("mix", "perturb"):
        fields[f"{agent}_p"] = (rates or {})[f"p_{agent}"]
    config = dict(START_SETTINGS, **settings)
    steps = QUICK_STUDY_STEPS if quick else config.pop("steps", env.steps)
    config.pop("steps", None)
    config["hidden"] = tuple(config["hidden"])
    learning_starts = max(config["batch_size"], steps // 50)
    return Config(env=env.env, steps=steps, seeds=seeds, seed=seed,
                  learning_starts=learning_starts, eval_every=steps // 10,
                  eval_episodes=QUICK_SMOKE["eval_episodes"] if quick else EVAL_EPISODES,
                  log_every=steps // 20, on_divergence="warn", **dict(env.fields), **config,
                  **fields, **({"grid_max_steps": QUICK_SMOKE["grid_max_steps"]} if quick
                               else {}))
