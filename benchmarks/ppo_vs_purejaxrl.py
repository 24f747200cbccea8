"""npvdqn's PPO beside PureJaxRL's `ppo.py`, with the same settings (docs/family.md, docs/speed.md).

    python benchmarks/ppo_vs_purejaxrl.py curves --ppo PATH/ppo.py --python VENV/bin/python
    python benchmarks/ppo_vs_purejaxrl.py speed --ppo PATH/ppo.py --python VENV/bin/python

PATH/ppo.py is a copy of PureJaxRL's `purejaxrl/ppo.py` with its `wrappers.py` beside it, run
by `benchmarks/purejaxrl_ppo_child.py` in VENV (JAX, gymnax 0.0.x — the five-value `step`
that `ppo.py` unpacks —, flax, optax, distrax), a Python of its own. Both sides use
PureJaxRL's CartPole settings (`config.Config`'s ppo_* defaults, `PUREJAXRL_CONFIG`) on the
same gymnax environments. What differs, by design: PureJaxRL's gymnax `done` merges the time
limit into a termination, npvdqn bootstraps through a truncation (docs/decisions.md).

`curves`: each side trains `--seeds` seeds of each environment; every finished training
episode's return is put in the bin of `--every` transitions in which it ended (PureJaxRL's
`timestep · NUM_ENVS`, npvdqn's episodes.csv `step`: a seed's transitions so far), a seed's
bin is the mean of its episodes there, and each bin gets the mean over seeds with a 95%
t-interval. It writes OUT/curves.json, OUT/curves.md (the table of intervals, and whether
the two overlap in every bin) and OUT/curves.png (the figure of docs/family.md).

`speed`: env steps per second of all seeds together, 1 and 10 seeds (`--seed-counts`), each
case a fresh process timed after its compile; npvdqn at one XLA thread, XLA's default threads
and (several seeds) one worker per core, PureJaxRL at one thread and the default; per round
each side's best setting, and the ratio npvdqn / PureJaxRL within the round; medians over
`--rounds` rounds. Time it on a quiet machine only.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np
import tyro
from scipy import stats

from npvdqn.io.provenance import provenance

ROOT = Path(__file__).resolve().parents[1]
CHILD = Path(__file__).with_name("purejaxrl_ppo_child.py")
ENVS = ("CartPole-v1", "Acrobot-v1")
PUREJAXRL_CONFIG = {"LR": 2.5e-4, "NUM_ENVS": 4, "NUM_STEPS": 128, "UPDATE_EPOCHS": 4,
                    "NUM_MINIBATCHES": 4, "GAMMA": 0.99, "GAE_LAMBDA": 0.95, "CLIP_EPS": 0.2,
                    "ENT_COEF": 0.01, "VF_COEF": 0.5, "MAX_GRAD_NORM": 0.5,
                    "ACTIVATION": "tanh", "ANNEAL_LR": True}
"""`ppo.py`'s `__main__` config (CartPole) without ENV_NAME, TOTAL_TIMESTEPS and DEBUG."""

NPVDQN_CHILD = """
import json, sys
request = json.loads(sys.argv[1])
if request["threads"] == "default":
    import jax
    jax.devices()  # XLA's default pool, before npvdqn would start it with one thread
import npvdqn
config = npvdqn.Config(**request["config"])
result = npvdqn.train(config, workers=request["workers"])
print(json.dumps({"sps": result.summary["steps_per_second"],
                  "compile_seconds": result.summary["compile_seconds"]}))
"""


def npvdqn_config(env: str, *, seeds: int, steps: int, every: int,
                  truncation_is_termination: bool = False) -> dict:
    """npvdqn's Config fields for PureJaxRL's run of `env` (its defaults are PureJaxRL's)."""
    return {"env": f"gymnax:{env}", "algo": "ppo", "seeds": seeds, "steps": steps,
            "eval_every": every, "eval_episodes": 1, "log_every": every,
            "truncation_is_termination": truncation_is_termination}


def _run(command: list[str], env: dict | None = None) -> dict:
    done = subprocess.run(command, capture_output=True, text=True, env=env, cwd=ROOT)
    if done.returncode != 0:
        sys.exit(f"ppo_vs_purejaxrl: {command[0]} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def _versions(python: Path) -> dict:
    """The versions of what PureJaxRL's side imports, in its own Python."""
    names = ["jax", "jaxlib", "gymnax", "flax", "optax", "distrax"]
    code = ("import importlib.metadata as m, json; print(json.dumps({n: m.version(n) for n in "
            f"{names!r}}}))")
    return json.loads(subprocess.run([str(python), "-c", code], capture_output=True, text=True,
                                     check=True).stdout)


def _environment(threads: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    if threads == "one":
        from npvdqn.runners.threads import with_one_thread_flags

        env["XLA_FLAGS"] = with_one_thread_flags(env.get("XLA_FLAGS", ""))
    return env


def purejaxrl(ppo: Path, python: Path, env: str, *, seeds: int, steps: int, mode: str,
              threads: str = "default", repeats: int = 1, warm_up: bool = False) -> dict:
    request = {"path": str(ppo), "seeds": seeds, "seed": 0, "mode": mode, "repeats": repeats,
               "warm_up": warm_up,
               "config": {**PUREJAXRL_CONFIG, "ENV_NAME": env, "TOTAL_TIMESTEPS": steps}}
    return _run([str(python), str(CHILD), json.dumps(request)], _environment(threads))


def binned(episodes: list[np.ndarray], *, steps: int, every: int) -> np.ndarray:
    """[seeds, bins]: each seed's mean return of the episodes that ended in each bin of
    `every` transitions ((b·every, (b+1)·every]); NaN where none did. `episodes`: per seed
    an array of rows (transitions so far, return)."""
    bins = steps // every
    out = np.full((len(episodes), bins), np.nan)
    for s, rows in enumerate(episodes):
        index = np.minimum((rows[:, 0].astype(np.int64) - 1) // every, bins - 1)
        for b in range(bins):
            if (index == b).any():
                out[s, b] = rows[index == b, 1].mean()
    return out


def interval(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds (axis 0) and its 95% t-interval, per bin."""
    n = np.sum(~np.isnan(values), axis=0)
    mean = np.nanmean(values, axis=0)
    half = stats.t.ppf(0.975, np.maximum(n - 1, 1)) * np.nanstd(values, axis=0, ddof=1) / \
        np.sqrt(np.maximum(n, 1))
    return mean, mean - half, mean + half


def curves(ppo: Path, python: Path, seeds: int = 10, steps: int = 500_000, every: int = 25_000,
           envs: tuple[str, ...] = ENVS, workers: int = 0,
           truncation_is_termination: bool = False,
           out: Path = Path("results/ppo_vs_purejaxrl")) -> None:
    """Learning curves of both sides, their 95% intervals per bin, and whether they overlap.

    Args:
        ppo: The copy of PureJaxRL's ppo.py (its wrappers.py beside it).
        python: The Python that runs it.
        seeds: Seeds per side and environment.
        steps: Transitions per seed (PureJaxRL's TOTAL_TIMESTEPS).
        every: Transitions per bin of the curves.
        envs: gymnax environment ids.
        workers: npvdqn's processes (0: one per core).
        truncation_is_termination: npvdqn's GAE stops at a time limit as PureJaxRL's does
            (the one designed difference between the two sides, removed).
        out: Where curves.json, curves.md and curves.png go.
    """
    import npvdqn

    out.mkdir(parents=True, exist_ok=True)
    found = {}
    for env in envs:
        theirs = purejaxrl(ppo, python, env, seeds=seeds, steps=steps, mode="curves")
        config = npvdqn.Config(**npvdqn_config(env, seeds=seeds, steps=steps, every=every,
                                               truncation_is_termination=truncation_is_termination))
        run = npvdqn.train(config, out=out / f"npvdqn-{env}", overwrite=True, workers=workers)
        ours = [g[["step", "return"]].to_numpy(float) for _, g in run.episodes.groupby("seed")]
        sides = {"npvdqn": binned(ours, steps=steps, every=every),
                 "purejaxrl": binned([np.asarray(e, float) for e in theirs["episodes"]],
                                     steps=steps, every=every)}
        found[env] = {name: dict(zip(("mean", "low", "high"), map(np.ndarray.tolist,
                                                                   interval(v)), strict=True))
                      for name, v in sides.items()}
        a, b = found[env]["npvdqn"], found[env]["purejaxrl"]
        found[env]["overlap"] = [lo1 <= hi2 and lo2 <= hi1 for lo1, hi1, lo2, hi2 in
                                 zip(a["low"], a["high"], b["low"], b["high"], strict=True)]
    meta = {"seeds": seeds, "steps": steps, "every": every, "config": PUREJAXRL_CONFIG,
            "truncation_is_termination": truncation_is_termination,
            "npvdqn": provenance(), "purejaxrl_python": _versions(python),
            "command": sys.argv}
    (out / "curves.json").write_text(json.dumps({**meta, "envs": found}, indent=2) + "\n")
    (out / "curves.md").write_text(table(found, every=every))
    figure(found, every=every, path=out / "curves.png")
    print(table(found, every=every))


def table(found: dict, *, every: int) -> str:
    lines = []
    for env, sides in found.items():
        a, b = sides["npvdqn"], sides["purejaxrl"]
        lines += [f"### {env}: mean training return per bin, 95% interval over seeds", "",
                  "| transitions | npvdqn | PureJaxRL | overlap |", "| --- | --- | --- | --- |"]
        for i, ok in enumerate(sides["overlap"]):
            lines.append(f"| {(i + 1) * every:,} | {a['mean'][i]:.1f} [{a['low'][i]:.1f}, "
                         f"{a['high'][i]:.1f}] | {b['mean'][i]:.1f} [{b['low'][i]:.1f}, "
                         f"{b['high'][i]:.1f}] | {'yes' if ok else 'NO'} |")
        lines += ["", f"overlap in every bin: {'yes' if all(sides['overlap']) else 'no'}", ""]
    return "\n".join(lines)


def figure(found: dict, *, every: int, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(found), figsize=(5 * len(found), 3.5), squeeze=False)
    for ax, (env, sides) in zip(axes[0], found.items(), strict=True):
        for name in ("npvdqn", "purejaxrl"):
            side = sides[name]
            x = every * np.arange(1, len(side["mean"]) + 1)
            ax.plot(x, side["mean"], label=name)
            ax.fill_between(x, side["low"], side["high"], alpha=0.25)
        ax.set(title=env, xlabel="transitions per seed", ylabel="training episode return")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def speed(ppo: Path, python: Path, rounds: int = 5, steps: int = 500_000,
          seed_counts: tuple[int, ...] = (1, 10), env: str = "CartPole-v1",
          repeats: int = 1, purejaxrl_warm_up: bool = False) -> None:
    """Env steps/s of both sides, each at its best setting per round; same-round medians.

    Args:
        ppo: The copy of PureJaxRL's ppo.py (its wrappers.py beside it).
        python: The Python that runs it.
        rounds: Rounds; each runs every case once, in a fresh process.
        steps: Transitions per seed of each timed run.
        seed_counts: Seeds of the cases.
        env: The gymnax environment id.
        repeats: PureJaxRL's timed calls per case (their median).
        purejaxrl_warm_up: One untimed call of PureJaxRL's compiled program before its timed
            ones (the sittings before 2026-12-25). Off, both sides are timed on their
            program's first call after its compile, as a training run is.
    """
    ratios = {n: [] for n in seed_counts}
    for r in range(rounds):
        for seeds in seed_counts:
            ours = {}
            settings = [("one", 1), ("default", 1)] + ([("one", 0)] if seeds > 1 else [])
            for threads, workers in settings:
                request = {"threads": threads, "workers": workers,
                           "config": npvdqn_config(env, seeds=seeds, steps=steps,
                                                   every=steps)}
                name = f"{threads} thread(s)" if workers else "a worker per core"
                ours[name] = _run([sys.executable, "-c", NPVDQN_CHILD, json.dumps(request)],
                                  _environment(threads))["sps"]
            theirs = {f"{threads} thread(s)": purejaxrl(ppo, python, env, seeds=seeds,
                                                        steps=steps, mode="speed",
                                                        threads=threads,
                                                        repeats=repeats,
                                                        warm_up=purejaxrl_warm_up)["sps"]
                      for threads in ("one", "default")}
            best_ours, best_theirs = max(ours.values()), max(theirs.values())
            ratios[seeds].append(best_ours / best_theirs)
            print(f"round {r + 1}, {seeds} seed(s): npvdqn {_shown(ours)}; PureJaxRL "
                  f"{_shown(theirs)}; best/best {best_ours / best_theirs:.2f}", flush=True)
    for seeds, values in ratios.items():
        print(f"same-round ratio npvdqn / PureJaxRL, {seeds} seed(s): median "
              f"{statistics.median(values):.2f} (min {min(values):.2f}, max {max(values):.2f};"
              f" rounds: {', '.join(f'{v:.2f}' for v in values)})")


def _shown(rates: dict) -> str:
    return ", ".join(f"{name} {sps:,.0f}/s" for name, sps in rates.items())


if __name__ == "__main__":
    tyro.extras.subcommand_cli_from_dict({"curves": curves, "speed": speed})
