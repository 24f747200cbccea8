"""A study as a file: its environments, agents, seeds and hypotheses (`npvdqn study --spec`).

A spec is TOML (or, from Python, a dict of the same shape). It is read and checked whole here,
every cell's Config built, before anything trains: an unknown key, an agent field Config lacks,
a hypothesis naming an agent the spec lacks or an environment without its best score is a
`ConfigError` naming it (one line, exit code 2 at the command line). docs/studies.md describes
the shape; `npvdqn.jobs.study.spec_study` runs it and `npvdqn.analysis.spec_report`, the one
study engine, reports it — the two committed studies too, whose files are experiments/core.toml
and experiments/powered.toml (`presets.CORE_SPEC`, `presets.POWERED_SPEC`).
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from npvdqn.config import PPO_ALGOS, PQN_ALGOS, Config, ConfigError

METRIC_NAMES = ("final", "auc")
TEST_NAMES = ("difference", "equivalence", "permutation")
"""`difference`: the sign-flip test of D = 0; `equivalence`: TOST against ±δ; `permutation`:
the core study's directional test of the difference of aggregate IQMs (or of one
environment's means), labels permuted within each environment."""
DIRECTIONS = {"higher": +1, "lower": -1}
PER_ENV_COLUMNS = ("seeds", "raw final", "final", "final (mean [95% CI])", "final IQM", "auc",
                   "AUC (mean [95% CI])", "Q' acted", "differs", "Q")
"""The per-environment tables' columns a spec may choose (`[report] columns`), by header."""
SPEC_FILE = "spec.json"
"""The spec as a study folder keeps it (the report reads it from there)."""
SPEC_TUNING_SEED = 2000
"""The tuning stage's seeds start here (a power rule's pilot's at 1000, the cells' at 0)."""

_TOP = {"name", "seeds", "delta", "base", "environments", "agents", "hypotheses", "plan",
        "exploratory", "report", "suite", "tuning"}
STAGED_SUITES = {"powered": "tuning and admission, the controls' rates from a pilot and the "
                            "power rule over both families",
                 "study3": "three learners' settings and admission per environment, a pilot of "
                           "three agents and the power rule over six hypotheses"}
"""The committed studies whose stages before the cells the spec engine does not run."""
_ENV = {"env", "name", "steps", "random", "best", "best_source", "max_reward", "min_reward",
        "reward_once", "why", "score", "score_limit"}
_AGENT = {"name", "label", "learner"}
_HYPOTHESIS = {"x", "y", "metric", "test", "delta", "family", "key", "claim", "direction",
               "env", "caveat"}
_PAIR = {"x", "y"}
_REPORT = {"columns", "digits", "normalise"}
_SEED_RULE = {"pilot", "min", "max"}
_TUNING = {"agent", "seeds", "metric", "grid"}
_SET_BY_THE_SPEC = {"env", "steps", "seeds", "seed"}
_CONFIG_FIELDS = {f.name for f in dataclasses.fields(Config)}


@dataclass(frozen=True)
class EnvSpec:
    """One environment: its budget, the two ends of its normalised score and its reward range."""

    name: str
    env: str
    steps: int
    random: float | None
    """The uniform random policy's score; measured by the study when None."""
    best: float
    best_source: str
    fields: dict
    """Config fields this environment needs, the same for every agent."""
    max_reward: float | None = None
    """The largest reward of one step, if known: it bounds Q (`analysis.scores.q_bound`)."""
    reward_once: bool = False
    """True when a positive reward is paid at most once an episode and every other is ≤ 0."""
    why: str = ""
    """What the environment asks of an agent (its table's paragraph says it)."""
    score_limit: int = 0
    """0: an episode scores its return; else its speed, 1 − length / `score_limit` (0 when it
    ran to the limit), for a task whose return is only "reached the goal or not"."""
    min_reward: float | None = None
    """The smallest reward of one step, if known (with `max_reward`, a C51 support's ends)."""

    def episode_scores(self, returns, lengths):
        """Each episode's score (numpy arrays of its returns and lengths)."""
        if self.score_limit:
            return 1.0 - np.asarray(lengths, dtype=float) / self.score_limit
        return np.asarray(returns)


@dataclass(frozen=True)
class AgentSpec:
    name: str
    label: str
    fields: dict
    """Config fields over the spec's base; a field given as a table is one value per
    environment, by name (the core study's `mix` rates)."""
    learner: str = ""
    """A staged suite's learner the agent belongs to (study 3: `dqn`, `rainbow`, `ppo`), each
    with its own settings and admission per environment; "" in a study of one learner."""

    def fields_on(self, env: EnvSpec) -> dict:
        """The agent's fields on `env`: a per-environment table gives `env`'s value."""
        found = {}
        for key, value in self.fields.items():
            if isinstance(value, dict):
                if env.name not in value:
                    raise ConfigError(f"agents[{self.name}].{key}", value,
                                      f"a table of one value per environment lacks {env.name}")
                value = value[env.name]
            found[key] = tuple(value) if isinstance(value, list) else value
        return found


@dataclass(frozen=True)
class Hypothesis:
    """`x − y` on `metric`: a difference test, an equivalence test within ±`delta`, or the
    directional permutation test (`direction` +1: x > y, −1: x < y; on one environment's
    means where `env` names it); Holm within its `family`. A spec's hypothesis with a list of
    metrics or tests is one of these per metric and test, all with its key."""

    key: str
    claim: str
    x: str
    y: str
    metric: str
    test: str
    delta: float
    family: str
    direction: int = 0
    env: str | None = None
    caveat: str = ""
    """What a reader must know beside the verdict (printed under the tests' table)."""


@dataclass(frozen=True)
class SeedRule:
    """Seeds a cell: `count`, or (`pilot` > 0) the power rule: the smallest N in [low, high]
    whose tests find a difference of δ with power 0.8, from the variances of a pilot of
    `pilot` seeds."""

    count: int = 0
    pilot: int = 0
    low: int = 0
    high: int = 0


@dataclass(frozen=True)
class TuningSpec:
    """The tuning stage: on each environment, `agent` trains once per point of `grid` (each a
    set of Config fields) on `seeds` tuning seeds; the point whose mean normalised `metric`
    is highest (the first on a tie) is given to every agent on that environment."""

    agent: str
    seeds: int
    metric: str
    grid: tuple[dict, ...]


@dataclass(frozen=True)
class StudySpec:
    name: str
    seeds: SeedRule
    delta: float
    base: dict
    environments: tuple[EnvSpec, ...]
    agents: tuple[AgentSpec, ...]
    hypotheses: tuple[Hypothesis, ...]
    source: dict
    """The spec as given (TOML tables as dicts): what the study folder keeps as spec.json."""
    plan: str = ""
    """Where the hypotheses were registered before the results existed (the tests' heading)."""
    exploratory: tuple[tuple[str, str], ...] = ()
    """Agent pairs whose D the report shows without a test."""
    columns: tuple[str, ...] = ("seeds", "raw final", "final", "auc", "differs", "Q")
    """The per-environment tables' columns (`PER_ENV_COLUMNS`)."""
    digits: int = 3
    """Decimals of the per-environment tables' intervals (the tests' have 3)."""
    normalise: str = "curves"
    """`curves`: a seed's metric is read off its normalised curve; `metric`: the measured
    curve's metric is normalised (`analysis.spec_report.StudyData.scores`)."""
    suite: str = ""
    """The committed staged study this file is (`powered`): `npvdqn study --suite NAME` runs
    it, since its stages before the cells are not the spec engine's."""
    tuning: TuningSpec | None = None

    def agent(self, name: str) -> AgentSpec:
        return next(a for a in self.agents if a.name == name)

    @property
    def learners(self) -> tuple[str, ...]:
        """The learners its agents belong to, in the agents' order (none in a study of one)."""
        return tuple(dict.fromkeys(a.learner for a in self.agents if a.learner))

    def config(self, env: EnvSpec, agent: AgentSpec, *, seeds: int, seed: int = 0,
               tuned: dict | None = None) -> Config:
        """One cell's Config: the base, the environment's fields, the tuning stage's choice
        for the environment (`tuned`), the agent's; unless they set them, a replay learner
        learning from max(batch size, 2% of the budget) on (as the powered study; a rollout
        learner, PPO or PQN, has no such field), ten greedy evaluations of ten episodes,
        train_log in 20 bins; a diverging seed is recorded and the cell finishes (a divergence
        is a result)."""
        fields = {"eval_every": env.steps // 10, "eval_episodes": 10,
                  "log_every": max(env.steps // 20, 1), "on_divergence": "warn",
                  **self.base, **env.fields, **(tuned or {}), **agent.fields_on(env)}
        if fields.get("algo", Config.algo) not in PPO_ALGOS + PQN_ALGOS:
            fields.setdefault("learning_starts",
                              max(fields.get("batch_size", Config.batch_size), env.steps // 50))
        return Config.from_dict({"env": env.env, "steps": env.steps, "seeds": seeds,
                                 "seed": seed, **fields})


def _table(value, where: str) -> dict:
    if not isinstance(value, dict):
        raise ConfigError(where, value, "must be a table")
    return value


def _unknown(table: dict, where: str, allowed: set[str], *, config_fields: bool = False) -> None:
    for key in table:
        if key in allowed:
            continue
        if config_fields and key in _SET_BY_THE_SPEC:
            raise ConfigError(f"{where}.{key}", table[key],
                              "set by the spec itself (environments' env and steps, seeds)")
        if not (config_fields and key in _CONFIG_FIELDS):
            known = sorted(allowed) + (["any Config field"] if config_fields else [])
            raise ConfigError(f"{where}.{key}", table[key],
                              f"unknown key; allowed: {', '.join(known)}")


def _number(table: dict, key: str, where: str, default=None, *, low: float | None = None):
    value = table.get(key, default)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or \
            (low is not None and value <= low):
        bound = f" above {low}" if low is not None else ""
        raise ConfigError(f"{where}.{key}", value, f"must be a number{bound}")
    return float(value)


def _integer(table: dict, key: str, where: str, *, low: int = 1) -> int:
    value = table.get(key)
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ConfigError(f"{where}.{key}", value, f"must be an integer >= {low}")
    return value


def _name(table: dict, key: str, where: str, default: str | None = None) -> str:
    value = table.get(key, default)
    if not isinstance(value, str) or not value or "/" in value:
        raise ConfigError(f"{where}.{key}", value, "must be a non-empty name without '/'")
    return value


def known_best(env: str) -> tuple[float, str] | None:
    """The best score of an environment that knows its own, and where it comes from."""
    if env == "cartpole":
        return 500.0, "computed: +1 a step up to the 500-step limit"
    if env == "gridworld":
        from npvdqn.envs.gridworld import optimal_return

        return float(optimal_return()), "computed: npvdqn.envs.gridworld.optimal_return()"
    if env.startswith("toytext:"):
        from npvdqn.envs.toytext import optimal_return

        return float(optimal_return(env.removeprefix("toytext:"))), (
            "computed: npvdqn.envs.toytext.optimal_return (backward induction on the table)")
    return None


def _environment(table, index: int) -> EnvSpec:
    where = f"environments[{index}]"
    table = _table(table, where)
    _unknown(table, where, _ENV, config_fields=True)
    env = _name(table, "env", where).strip()
    name = _name(table, "name", where, env.split(":")[-1].split("(")[0].lower())
    best = _number(table, "best", where)
    source = table.get("best_source")
    if best is None:
        known = known_best(env)
        if known is None:
            raise ConfigError(f"{where}.best", None, f"required: {env} does not know its best "
                                                     "score (give best = <number>)")
        best, source = known[0], source or known[1]
    random = _number(table, "random", where)
    if random is not None and random >= best:
        raise ConfigError(f"{where}.random", random, f"must be below best ({best})")
    once = table.get("reward_once", False)
    if not isinstance(once, bool):
        raise ConfigError(f"{where}.reward_once", once, "must be true or false")
    limit = 0
    if table.get("score", "return") == "speed":
        limit = _integer(table, "score_limit", where)
    elif table.get("score", "return") != "return":
        raise ConfigError(f"{where}.score", table["score"], "allowed: return, speed")
    fields = {k: v for k, v in table.items() if k not in _ENV}
    low, high = _number(table, "min_reward", where), _number(table, "max_reward", where)
    if low is not None and high is not None and low > high:
        raise ConfigError(f"{where}.min_reward", low, f"must be <= max_reward ({high})")
    return EnvSpec(name, env, _integer(table, "steps", where, low=10), random, best,
                   str(source or "given by the spec"), fields, high, once,
                   str(table.get("why", "")), limit, low)


def _agent(table, index: int) -> AgentSpec:
    where = f"agents[{index}]"
    table = _table(table, where)
    _unknown(table, where, _AGENT, config_fields=True)
    name = _name(table, "name", where)
    learner = _name(table, "learner", where) if "learner" in table else ""
    return AgentSpec(name, str(table.get("label", name)),
                     {k: v for k, v in table.items() if k not in _AGENT}, learner)


def _pair(table, where: str, agents: set[str]) -> tuple[str, str]:
    for side in ("x", "y"):
        if table.get(side) not in agents:
            raise ConfigError(f"{where}.{side}", table.get(side),
                              f"names no agent of the spec; agents: {', '.join(sorted(agents))}")
    if table["x"] == table["y"]:
        raise ConfigError(f"{where}.y", table["y"], "must be another agent than x")
    return table["x"], table["y"]


def _names(table: dict, key: str, where: str, default: str, allowed) -> list[str]:
    """`table[key]`: one name or a list of them, each one of `allowed`."""
    value = table.get(key, default)
    for name in value if isinstance(value, list) and value else [value]:
        if name not in allowed:
            raise ConfigError(f"{where}.{key}", name, f"allowed: {', '.join(allowed)}")
    return value if isinstance(value, list) else [value]


def _hypothesis(table, index: int, agents: set[str], envs: set[str], delta: float
                ) -> tuple[Hypothesis, ...]:
    """One spec hypothesis: a Hypothesis per metric and test it names."""
    where = f"hypotheses[{index}]"
    table = _table(table, where)
    _unknown(table, where, _HYPOTHESIS)
    x, y = _pair(table, where, agents)
    metrics = _names(table, "metric", where, "final", METRIC_NAMES)
    tests = _names(table, "test", where, "difference", TEST_NAMES)
    margin = _number(table, "delta", where, delta, low=0.0)
    direction = 0
    if "permutation" in tests:
        direction = DIRECTIONS.get(table.get("direction"), 0)
        if not direction:
            raise ConfigError(f"{where}.direction", table.get("direction"),
                              "a permutation test's claim: higher or lower")
    env = table.get("env")
    if env is not None and (env not in envs or tests != ["permutation"]):
        raise ConfigError(f"{where}.env", env, "names one environment of the spec, for a "
                                               f"permutation test; environments: "
                                               f"{', '.join(sorted(envs))}")
    verbs = {"difference": "differs from", "equivalence": "is within ±δ of",
             "permutation": "scores higher than" if direction > 0 else "scores lower than"}
    key = str(table.get("key", f"H{index + 1}"))
    return tuple(Hypothesis(key, str(table.get("claim", f"{x} {verbs[test]} {y}")), x, y,
                            metric, test, margin, str(table.get("family", test)), direction,
                            env, str(table.get("caveat", "")))
                 for metric in metrics for test in tests)


def _report(table) -> dict:
    """The `[report]` table: the per-environment columns and the intervals' decimals."""
    table = _table(table, "report")
    _unknown(table, "report", _REPORT)
    found = {}
    if "columns" in table:
        columns = table["columns"]
        bad = next((c for c in columns if c not in PER_ENV_COLUMNS), None) \
            if isinstance(columns, list) and columns else columns
        if bad is not None:
            raise ConfigError("report.columns", bad, f"allowed: {', '.join(PER_ENV_COLUMNS)}")
        found["columns"] = tuple(columns)
    if "digits" in table:
        found["digits"] = _integer(table, "digits", "report", low=1)
    if "normalise" in table:
        found["normalise"] = _names(table, "normalise", "report", "curves",
                                    ("curves", "metric"))[0]
    return found


def _seeds(value) -> SeedRule:
    if isinstance(value, dict):
        _unknown(value, "seeds", _SEED_RULE)
        rule = SeedRule(pilot=_integer(value, "pilot", "seeds", low=2),
                        low=_integer(value, "min", "seeds", low=2),
                        high=_integer(value, "max", "seeds", low=2))
        if rule.high < rule.low:
            raise ConfigError("seeds.max", rule.high, f"must be >= seeds.min ({rule.low})")
        return rule
    return SeedRule(count=_integer({"seeds": value}, "seeds", "spec", low=2))


def _tuning(value, agents: tuple[AgentSpec, ...]) -> TuningSpec | None:
    """The `[tuning]` table: its agent, seeds, metric and grid; a grid field that an agent
    sets itself would hide the choice from it, so it is refused."""
    if value is None:
        return None
    table = _table(value, "tuning")
    _unknown(table, "tuning", _TUNING)
    names = [a.name for a in agents]
    if table.get("agent") not in names:
        raise ConfigError("tuning.agent", table.get("agent"),
                          f"names no agent of the spec; agents: {', '.join(names)}")
    grid = table.get("grid")
    if not isinstance(grid, list) or not grid:
        raise ConfigError("tuning.grid", grid, "must list one or more tables of Config fields")
    for index, point in enumerate(grid):
        where = f"tuning.grid[{index}]"
        _unknown(_table(point, where), where, set(), config_fields=True)
        for agent in agents:
            shared = sorted(set(point) & set(agent.fields))
            if shared:
                raise ConfigError(f"agents[{agent.name}].{shared[0]}",
                                  agent.fields[shared[0]], "is tuned (tuning.grid sets it): "
                                  "leave it to the tuning stage or take it out of the grid")
    metric = _names(table, "metric", "tuning", "auc", METRIC_NAMES)
    if len(metric) != 1:
        raise ConfigError("tuning.metric", table["metric"], "one of final, auc")
    return TuningSpec(table["agent"], _integer(table, "seeds", "tuning", low=1), metric[0],
                      tuple(grid))


def _suite(source: dict) -> str:
    suite = source.get("suite", "")
    if suite and suite not in STAGED_SUITES:
        raise ConfigError("spec.suite", suite, f"allowed: {', '.join(STAGED_SUITES)}")
    return suite


def parse_spec(source: dict) -> StudySpec:
    """The spec of `source` (a TOML document's tables), checked whole; every cell's Config is
    built once here, so a bad field value is refused before anything trains."""
    _table(source, "spec")
    _unknown(source, "spec", _TOP)
    for key in ("environments", "agents", "hypotheses"):
        if not isinstance(source.get(key), list) or not source[key]:
            raise ConfigError(f"spec.{key}", source.get(key), "must list one or more tables "
                                                             f"([[{key}]])")
    base = _table(source.get("base", {}), "base")
    _unknown(base, "base", set(), config_fields=True)
    delta = _number(source, "delta", "spec", 0.05, low=0.0)
    environments = tuple(_environment(t, i) for i, t in enumerate(source["environments"]))
    agents = tuple(_agent(t, i) for i, t in enumerate(source["agents"]))
    for kind, names in (("environments", [e.name for e in environments]),
                        ("agents", [a.name for a in agents])):
        twice = next((n for n in names if names.count(n) > 1), None)
        if twice:
            raise ConfigError(f"{kind}.name", twice, "appears twice; give each its own name")
    suite = _suite(source)
    learning = next((a for a in agents if a.learner), None)
    if learning is not None and not suite:
        raise ConfigError(f"agents[{learning.name}].learner", learning.learner,
                          "is for a staged suite's agents (each learner's settings and admission "
                          f"are its stages'): {', '.join(STAGED_SUITES)}; leave it out")
    names = {a.name for a in agents}
    hypotheses = tuple(h for i, t in enumerate(source["hypotheses"])
                       for h in _hypothesis(t, i, names, {e.name for e in environments}, delta))
    exploratory = tuple(_pair(_table(t, f"exploratory[{i}]"), f"exploratory[{i}]", names)
                        for i, t in enumerate(source.get("exploratory", [])))
    for i, t in enumerate(source.get("exploratory", [])):
        _unknown(t, f"exploratory[{i}]", _PAIR)
    spec = StudySpec(_name(source, "name", "spec"), _seeds(source.get("seeds", 10)), delta, base,
                     environments, agents, hypotheses, source, str(source.get("plan", "")),
                     exploratory, **_report(source.get("report", {})), suite=suite,
                     tuning=_tuning(source.get("tuning"), agents))
    points = spec.tuning.grid if spec.tuning else ({},)
    for env in environments:
        for index, point in enumerate(points):
            for agent in agents:
                try:  # a bad value: refused before any training
                    spec.config(env, agent, seeds=1, tuned=point)
                except ConfigError as error:
                    where = f" with tuning.grid[{index}]" if point else ""
                    raise ConfigError(f"agents[{agent.name}].{error.field} on {env.name}"
                                      f"{where}", error.value, error.allowed) from None
    return spec


def _source(spec: str | Path | dict) -> dict:
    """The tables of a TOML file's path, or the dict given."""
    if isinstance(spec, dict):
        return spec
    path = Path(spec)
    try:
        return tomllib.loads(path.read_text())
    except OSError as error:
        raise ConfigError("spec", str(path), f"cannot be read ({error.strerror})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise ConfigError("spec", str(path), f"is not TOML ({error})") from None


def load_spec(spec: str | Path | dict) -> StudySpec:
    """A spec from a TOML file's path, or a dict of the same shape."""
    return parse_spec(_source(spec))


def staged_suite_of(spec: str | Path | dict) -> str:
    """The staged suite (`STAGED_SUITES`) a spec file or dict says it is, before it is checked
    whole (study 3's file takes its environments' ids from the powered study's); "" if none."""
    suite = _source(spec).get("suite", "")
    return suite if isinstance(suite, str) and suite in STAGED_SUITES else ""
