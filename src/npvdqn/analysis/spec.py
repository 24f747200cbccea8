"""A study as a file: its environments, agents, seeds and hypotheses (`npvdqn study --spec`).

A spec is TOML (or, from Python, a dict of the same shape). It is read and checked whole here,
every cell's Config built, before anything trains: an unknown key, an agent field Config lacks,
a hypothesis naming an agent the spec lacks or an environment without its best score is a
`ConfigError` naming it (one line, exit code 2 at the command line). docs/studies.md describes
the shape; `npvdqn.jobs.study.spec_study` runs it and `npvdqn.analysis.spec_report` reports it.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass
from pathlib import Path

from npvdqn.config import Config, ConfigError

METRIC_NAMES = ("final", "auc")
TEST_NAMES = ("difference", "equivalence")
SPEC_FILE = "spec.json"
"""The spec as a study folder keeps it (the report reads it from there)."""

_TOP = {"name", "seeds", "delta", "base", "environments", "agents", "hypotheses"}
_ENV = {"env", "name", "steps", "random", "best", "best_source", "max_reward", "reward_once"}
_AGENT = {"name", "label"}
_HYPOTHESIS = {"x", "y", "metric", "test", "delta", "family", "key", "claim"}
_SEED_RULE = {"pilot", "min", "max"}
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


@dataclass(frozen=True)
class AgentSpec:
    name: str
    label: str
    fields: dict
    """Config fields over the spec's base."""


@dataclass(frozen=True)
class HypothesisSpec:
    """`x − y` on `metric`: a difference test, or an equivalence test within ±`delta`; Holm
    within its `family`."""

    key: str
    claim: str
    x: str
    y: str
    metric: str
    test: str
    delta: float
    family: str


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
class StudySpec:
    name: str
    seeds: SeedRule
    delta: float
    base: dict
    environments: tuple[EnvSpec, ...]
    agents: tuple[AgentSpec, ...]
    hypotheses: tuple[HypothesisSpec, ...]
    source: dict
    """The spec as given (TOML tables as dicts): what the study folder keeps as spec.json."""

    def agent(self, name: str) -> AgentSpec:
        return next(a for a in self.agents if a.name == name)

    def config(self, env: EnvSpec, agent: AgentSpec, *, seeds: int, seed: int = 0) -> Config:
        """One cell's Config: the base, the environment's fields, the agent's; unless they set
        them, learning from max(batch size, 2% of the budget) on (as the powered study), ten
        greedy evaluations of ten episodes, train_log in 20 bins; a diverging seed is recorded
        and the cell finishes (a divergence is a result)."""
        fields = {"eval_every": env.steps // 10, "eval_episodes": 10,
                  "log_every": max(env.steps // 20, 1), "on_divergence": "warn",
                  **self.base, **env.fields, **agent.fields}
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
    source = table.get("best_source", "given by the spec")
    if best is None:
        known = known_best(env)
        if known is None:
            raise ConfigError(f"{where}.best", None, f"required: {env} does not know its best "
                                                     "score (give best = <number>)")
        best, source = known
    random = _number(table, "random", where)
    if random is not None and random >= best:
        raise ConfigError(f"{where}.random", random, f"must be below best ({best})")
    once = table.get("reward_once", False)
    if not isinstance(once, bool):
        raise ConfigError(f"{where}.reward_once", once, "must be true or false")
    fields = {k: v for k, v in table.items() if k not in _ENV}
    return EnvSpec(name, env, _integer(table, "steps", where, low=10), random, best, str(source),
                   fields, _number(table, "max_reward", where), once)


def _agent(table, index: int) -> AgentSpec:
    where = f"agents[{index}]"
    table = _table(table, where)
    _unknown(table, where, _AGENT, config_fields=True)
    name = _name(table, "name", where)
    return AgentSpec(name, str(table.get("label", name)),
                     {k: v for k, v in table.items() if k not in _AGENT})


def _hypothesis(table, index: int, agents: set[str], delta: float) -> HypothesisSpec:
    where = f"hypotheses[{index}]"
    table = _table(table, where)
    _unknown(table, where, _HYPOTHESIS)
    for side in ("x", "y"):
        if table.get(side) not in agents:
            raise ConfigError(f"{where}.{side}", table.get(side),
                              f"names no agent of the spec; agents: {', '.join(sorted(agents))}")
    if table["x"] == table["y"]:
        raise ConfigError(f"{where}.y", table["y"], "must be another agent than x")
    metric, test = table.get("metric", "final"), table.get("test", "difference")
    if metric not in METRIC_NAMES:
        raise ConfigError(f"{where}.metric", metric, f"allowed: {', '.join(METRIC_NAMES)}")
    if test not in TEST_NAMES:
        raise ConfigError(f"{where}.test", test, f"allowed: {', '.join(TEST_NAMES)}")
    margin = _number(table, "delta", where, delta, low=0.0)
    x, y = table["x"], table["y"]
    verb = "differs from" if test == "difference" else "is within ±δ of"
    claim = table.get("claim", f"{x} {verb} {y}")
    return HypothesisSpec(str(table.get("key", f"H{index + 1}")), str(claim), x, y, metric,
                          test, margin, str(table.get("family", test)))


def _seeds(value) -> SeedRule:
    if isinstance(value, dict):
        _unknown(value, "seeds", _SEED_RULE)
        rule = SeedRule(pilot=_integer(value, "pilot", "seeds", low=2),
                        low=_integer(value, "min", "seeds", low=2),
                        high=_integer(value, "max", "seeds", low=2))
        if rule.high < rule.low:
            raise ConfigError("seeds.max", rule.high, f"must be >= seeds.min ({rule.low})")
        return rule
    return SeedRule(count=_integer({"seeds": value}, "seeds", "spec", low=1))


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
    names = {a.name for a in agents}
    hypotheses = tuple(_hypothesis(t, i, names, delta) for i, t in enumerate(source["hypotheses"]))
    spec = StudySpec(_name(source, "name", "spec"), _seeds(source.get("seeds", 10)), delta, base,
                     environments, agents, hypotheses, source)
    for env in environments:
        for agent in agents:
            try:
                spec.config(env, agent, seeds=1)  # a bad value: refused before any training
            except ConfigError as error:
                raise ConfigError(f"agents[{agent.name}].{error.field} on {env.name}",
                                  error.value, error.allowed) from None
    return spec


def load_spec(spec: str | Path | dict) -> StudySpec:
    """A spec from a TOML file's path, or a dict of the same shape."""
    if isinstance(spec, dict):
        return parse_spec(spec)
    path = Path(spec)
    try:
        source = tomllib.loads(path.read_text())
    except OSError as error:
        raise ConfigError("spec", str(path), f"cannot be read ({error.strerror})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise ConfigError("spec", str(path), f"is not TOML ({error})") from None
    return parse_spec(source)
