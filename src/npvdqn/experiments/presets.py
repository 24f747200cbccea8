"""The paper's experiments as named sets of runs, and the studies' suites, agents and cell
configs, in one place, and where they live on disk.

Each experiment maps run names to Configs with the paper's settings (the Config defaults:
100,000 steps, 10 seeds). `quick` shrinks a Config to a smoke-test budget that keeps the
algorithm and the real 7×7 grid. A reproduction stores run `r` of experiment `e` in `OUT/e/r/`;
`read_experiments` loads every finished run back, without training anything. The studies'
environments and agents are read from their files beside this one (core.toml, powered.toml,
study3.toml: `CORE_SPEC`, `POWERED_SPEC`, `STUDY3_SPEC`); the cell configs are built here.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from npvdqn.config import PRESETS, Config
from npvdqn.experiments.spec import EnvSpec, StudySpec, load_spec, parse_spec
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


def _study_file(name: str) -> StudySpec:
    return load_spec(Path(__file__).with_name(f"{name}.toml"))


CORE_SPEC = _study_file("core")
"""The core study as a file (experiments/core.toml): its environments, agents (mix's rates
included), hypotheses and report settings."""
POWERED_SPEC = _study_file("powered")
"""The second study as a file (experiments/powered.toml): its candidate environments, agents,
hypotheses and report settings (its stages before the cells are `jobs.powered`'s)."""


def _study3_file() -> StudySpec:
    """experiments/study3.toml, each of its environments over the powered study's of that name
    (powered.toml: env id, reference score, why, reward facts), since study 3 runs on the
    powered study's environments with their frozen budgets."""
    source = tomllib.loads(Path(__file__).with_name("study3.toml").read_text())
    powered = {e["name"]: e for e in POWERED_SPEC.source["environments"]}
    return parse_spec(dict(source, environments=[{**powered[e["name"]], **e}
                                                 for e in source["environments"]]))


STUDY3_SPEC = _study3_file()
"""Study 3 as a file (experiments/study3.toml): its environments, agents with their learners,
hypotheses and report settings (its stages before the cells are `jobs.study3`'s)."""


def _suite_env(env: EnvSpec) -> SuiteEnv:
    return SuiteEnv(env.name, env.env, env.steps, env.best, env.best_source, env.why,
                    tuple(env.fields.items()), "speed" if env.score_limit else "return",
                    env.score_limit)


GYMNAX_README = ("gymnax 0.0.9 README, return of the gymnax-blines PPO/ES agent (the best "
                 "listed there)")
MINATAR_MAX_REWARD = 1.0
"""MinAtar's largest one-step reward: +1 an event (it bounds Q in the minatar report)."""
SUITES: dict[str, tuple[SuiteEnv, ...]] = {
    "core": tuple(_suite_env(e) for e in CORE_SPEC.environments),
    "minatar": tuple(
        SuiteEnv(game.lower(), f"gymnax:{game}-MinAtar", 1_000_000, best, GYMNAX_README,
                 "MinAtar (Young & Tian 2019) through gymnax, the 10×10×C grid flattened "
                 "for the MLP; meant for a GPU or a Ray cluster, not for this CPU")
        for game, best in (("Asterix", 15.0), ("Breakout", 28.0), ("Freeway", 58.0),
                           ("SpaceInvaders", 131.0))),
    "powered": tuple(_suite_env(e) for e in POWERED_SPEC.environments),
    "study3": tuple(_suite_env(e) for e in STUDY3_SPEC.environments),
}
"""The studies' suites: the core and powered ones from their files; `minatar` runs the core
study's agents on MinAtar's games. The powered suite's environments are the second study's
candidates (results/study2/PLAN.md): which of them are confirmatory is decided by the
admission rule on DQN's tuning runs; study 3's are the eight the powered study admitted, at
the budgets it froze (results/study3/PLAN.md)."""

RANDOM_EPISODES = 10_000
"""Episodes of the uniform random policy that measure each environment's random score."""
TUNING_FILE, PILOT_FILE, POWER_FILE = "tuning.json", "pilot.json", "power.json"
"""The second study's stage records in OUT: DQN's tuning and the admission (which environments
are confirmatory), the controls' rates, the power rule's seeds."""


STUDY_FILES = {"core": CORE_SPEC, "powered": POWERED_SPEC, "study3": STUDY3_SPEC}
"""The suites whose study is a file beside this module."""


def suite_spec(suite: str) -> StudySpec:
    """The spec of a suite's study, as its report reads it: its file (`STUDY_FILES`), or
    the core study's agents and hypotheses (H3's DiscountingChain aside) on the minatar games
    (mix at `MIX_P_DEFAULT`)."""
    if suite in STUDY_FILES:
        return STUDY_FILES[suite]
    source = CORE_SPEC.source
    envs = [{"name": e.name, "env": e.env, "steps": e.steps, "best": e.best,
             "best_source": e.best_source, "why": e.why, "max_reward": MINATAR_MAX_REWARD}
            for e in SUITES[suite]]
    agents = [dict(a, mix_p=MIX_P_DEFAULT) if "mix_p" in a else a for a in source["agents"]]
    return parse_spec(dict(source, name=suite, environments=envs, agents=agents,
                           hypotheses=[h for h in source["hypotheses"] if "env" not in h]))


@dataclass(frozen=True)
class Agent:
    """One agent of a study: its label in the report and its Config fields."""

    label: str
    fields: dict


def _agents(spec: StudySpec) -> dict[str, Agent]:
    """A study file's agents, their per-environment fields (mix's rates) left out."""
    return {a.name: Agent(a.label, {k: tuple(v) if isinstance(v, list) else v
                                    for k, v in a.fields.items() if not isinstance(v, dict)})
            for a in spec.agents}


AGENTS = _agents(CORE_SPEC)
"""The core study's agents: DQN; NPV-DQN as printed (paper rule, range, γ' = 0.7); NPV
intent/gap; its auxiliary-only control (`largest`: Q' learns, never acts); its fixed-mix
control (`mix`: Q' acts with the pilot's rate whatever the ambiguity); three heads (γ' = 0.9,
0.7); Fedus et al.'s hyperbolic acting over the same three heads. Everything else is the
Config default."""
MIX_P: dict[str, float] = dict(CORE_SPEC.agent("mix").fields["mix_p"])
"""`mix` agent: the probability that the short head acts on a greedy step, per environment of
the core suite (the pilot's rates, experiments/core.toml)."""
MIX_P_DEFAULT = 0.5
"""`mix` on an environment the pilot did not measure (the minatar suite)."""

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

POWERED_AGENTS = _agents(POWERED_SPEC)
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
    return Config(env=env.env, seeds=seeds, seed=seed, learning_starts=learning_starts,
                  **study_schedule(steps, quick=quick), **dict(env.fields), **config, **fields)


def study_schedule(steps: int, *, quick: bool) -> dict:
    """The fields every run of the powered study and study 3 shares: its budget, ten greedy
    evaluations of 30 episodes, train_log in 20 bins, a diverging seed recorded (the cell
    finishes); a quick run's evaluations have `QUICK_SMOKE`'s episodes and gridworld cut."""
    return dict(steps=steps, eval_every=steps // 10,
                eval_episodes=QUICK_SMOKE["eval_episodes"] if quick else EVAL_EPISODES,
                log_every=steps // 20, on_divergence="warn",
                **({"grid_max_steps": QUICK_SMOKE["grid_max_steps"]} if quick else {}))


# ---- study 3 (`npvdqn study --suite study3`, results/study3/PLAN.md) ----

STUDY3_LEARNERS: dict[str, str] = {a.name: a.learner for a in STUDY3_SPEC.agents}
"""Each agent of study 3 and its learner (`dqn`, `rainbow`, `ppo`)."""
STUDY3_FIELDS = _agents(STUDY3_SPEC)
"""Each agent's own fields over its learner's settings (study3.toml)."""
POWERED_RESULTS = Path(__file__).resolve().parents[3] / "results" / "study2"
"""The powered study's folder in this repository: study 3 takes DQN's settings and admission
(tuning.json), the normalisation (normalisation.json) and, for H5's and H6's power, DQN's
tuning runs and npv's pilot from it, and compares its `dqn` and `npv` cells with its cells."""
REUSED_AGENTS = ("dqn", "npv")
"""The powered study's agents that study 3 would re-use where they reproduce bit for bit."""
REUSE_FILE = "reuse.json"
"""Study 3's record in OUT of whether its `dqn` and `npv` cells equal the powered study's."""
DISCOUNTS_FILE = "discounts.json"
"""Study 3's record in OUT of each DQN agent's discounts at each evaluation (H5, H6)."""
STUDY3_TUNING_SEED, STUDY3_TUNING_SEEDS = 3000, 5
STUDY3_PILOT_SEED = 4000
"""Study 3's pilot seeds start here, as many as its spec's `seeds.pilot` (4000–4004); its N is
in [seeds.min, seeds.max]."""
STUDY3_PILOT_AGENTS = {"dqn": "dqn-growing", "rainbow": "rainbow-npv", "ppo": "ppo-npv"}
"""Each learner's pilot agent (results/study3/PLAN.md, "The number of seeds")."""
STUDY3_GRIDS: dict[str, tuple[dict, ...]] = {
    "rainbow": tuple(dict(lr=lr, train_every=every) for lr in (2.5e-4, 1e-3) for every in (1, 10)),
    "ppo": tuple(dict(ppo_lr=lr, ppo_num_envs=envs) for lr in (2.5e-4, 1e-3) for envs in (4, 16)),
}
"""The 4-point grids, in the plan's order, tried where a learner's start fails the admission
rule by its final score only (DQN is not tuned again)."""
STUDY3_QUICK_ENVS = ("catch", "cartpole")
RAINBOW_KEEPS = ("lr", "batch_size", "buffer_size", "train_every", "target_update_every",
                 "eps_start", "eps_end", "exploration_fraction", "hidden", "loss")
"""The DQN cell's fields that Rainbow keeps beside its preset (results/study3/PLAN.md: the
DQN settings give the rest, ε's schedule included)."""


def with_rainbow(config: Config) -> Config:
    """`config` (a DQN cell's) with `--preset rainbow` beside its `RAINBOW_KEEPS` settings:
    Rainbow's parts from the preset, the rest the cell's."""
    return dataclasses.replace(config, **{**PRESETS["rainbow"],
                                          **{k: getattr(config, k) for k in RAINBOW_KEEPS}})


def c51_support(env: EnvSpec, gamma: float) -> dict:
    """The long head's C51 support from the environment's one-step rewards:
    [min(0, r_min), max(0, r_max)] / (1 − γ) (results/study3/PLAN.md), rounded to 9 decimals
    (1 − 0.99 is not exact in binary: the plan's [0, 100] would be [0, 99.99999999999991];
    the float32 support the heads use is the same either way)."""
    return dict(v_min=round(min(0.0, env.min_reward) / (1.0 - gamma), 9),
                v_max=round(max(0.0, env.max_reward) / (1.0 - gamma), 9))


def growths_to_gamma(config: Config) -> int:
    """Growths after which the growing discount reaches `gamma`: the smallest n with
    (1 − gamma_start)·gamma_growth^n <= 1 − gamma (114 for 0.9, 0.98 and 0.99)."""
    return math.ceil(math.log((1.0 - config.gamma) / (1.0 - config.gamma_start))
                     / math.log(config.gamma_growth))


_STUDY3_ENVS = {e.name: e for e in STUDY3_SPEC.environments}


def _study3_learner(env: SuiteEnv, learner: str, settings: dict[str, dict], *, seed: int,
                    seeds: int, quick: bool) -> Config:
    """A learner's run on `env` with its settings there (`settings[learner]`)."""
    if learner == "ppo":
        steps = QUICK_STUDY_STEPS if quick else env.steps
        return Config(env=env.env, algo="ppo", seeds=seeds, seed=seed,
                      **study_schedule(steps, quick=quick), **dict(env.fields), **settings["ppo"])
    dqn = powered_config(env, "dqn", settings["dqn"], seed=seed, seeds=seeds, quick=quick)
    if learner == "dqn":
        return dqn
    support = c51_support(_STUDY3_ENVS[env.name], dqn.gamma)
    return dataclasses.replace(with_rainbow(dqn), **support, **settings["rainbow"])



def study3_config(env: SuiteEnv, agent: str, settings: dict[str, dict], *, seed: int,
                  seeds: int, quick: bool = False) -> Config:
    """One run of study 3: the agent's learner on `env` (DQN: the powered study's cell with its
    frozen settings, `settings["dqn"]`; Rainbow: that cell with `--preset rainbow` beside its
    DQN settings, the environment's C51 support and `settings["rainbow"]`, a grid point or {};
    PPO: `--algo ppo`'s defaults with `settings["ppo"]`), then the agent's own fields; a
    growing discount grows every ⌊budget / (2 · 114)⌋ steps, so that γ reaches 0.99 at half
    of the budget, where ε reaches its end."""
    config = dataclasses.replace(
        _study3_learner(env, STUDY3_LEARNERS[agent], settings, seed=seed, seeds=seeds,
                        quick=quick), **STUDY3_FIELDS[agent].fields)
    if config.gamma_schedule == "growing":
        config = dataclasses.replace(
            config, gamma_every=config.steps // (2 * growths_to_gamma(config)))
    return config
