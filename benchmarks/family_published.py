"""The family's learning checks and their published-number comparisons.

`learning`: C51, QR-DQN, Rainbow and DQN with the growing discount on CartPole, 2 seeds,
200,000 steps, with CleanRL's c51.py CartPole settings (Adam 2.5e-4, batch 128, replay 10,000,
an update every 10 steps, a target copy every 500, ε 1 → 0.05 over half the budget, learning
from step 10,000; C51's and Rainbow's 101 atoms on [−100, 100]); the check is a mean final
greedy return >= 300 (docs/family.md).

`published`: members at their published references' settings and budgets, 5 seeds: C51 with
CleanRL's c51.py model-card settings on CartPole-v1 and Acrobot-v1 (500,000 steps), QR-DQN with
rl-baselines3-zoo's tuned Acrobot-v1 (100,000 steps) and CartPole-v1 (50,000 steps) settings.

    python benchmarks/family_published.py learning [--out runs/family] [--dry-run] [--rows ...]
    python benchmarks/family_published.py published [--out runs/family] [--dry-run] [--rows ...]

Each run is one `npvdqn train`; its final greedy return is summary.json's
`final_eval_return_mean`, and this script prints one line per run.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Annotated

import tyro

# CleanRL c51.py's defaults (its CartPole-v1 model card): the same for every member here
# (and for benchmarks/huber_divergence.py), as Config fields and as `npvdqn train` flags.
CLEANRL_C51_FIELDS = dict(lr=2.5e-4, batch_size=128, buffer_size=10_000, train_every=10,
                          target_update_every=500, eps_start=1.0, eps_end=0.05,
                          exploration_fraction=0.5, learning_starts=10_000, gamma=0.99,
                          hidden=(120, 84), algo="dqn")


def as_flags(fields: dict) -> list[str]:
    """`npvdqn train` flags of Config fields (a tuple's values after its one flag)."""
    flags = []
    for name, value in fields.items():
        flags += [f"--{name.replace('_', '-')}",
                  *(map(str, value) if isinstance(value, tuple) else [str(value)])]
    return flags


CLEANRL_C51 = as_flags(CLEANRL_C51_FIELDS)
SUPPORT = ["--atoms", "101", "--v-min", "-100", "--v-max", "100"]
MEMBERS = {
    "c51": ["--distributional", "c51", *SUPPORT],
    "qr": ["--distributional", "qr"],
    "rainbow": ["--preset", "rainbow", *SUPPORT],
    "growing": ["--gamma-schedule", "growing"],  # DQN, γ growing 0.9 -> 0.99 (Config's rule)
}
# The published rows: (member, env, npvdqn env, steps, flags beyond the member's), each with
# its reference's settings and budget (docs/family.md names the source of each number).
ZOO_QRDQN_ACROBOT = [  # rl-baselines3-zoo hyperparams/qrdqn.yml, Acrobot-v1 (tuned)
    "--distributional", "qr", "--quantiles", "25", "--hidden", "256", "256", "--lr", "6.3e-4",
    "--batch-size", "128", "--buffer-size", "50000", "--learning-starts", "128",
    "--gamma", "0.99", "--target-update-every", "250", "--train-every", "1",
    "--exploration-fraction", "0.12", "--eps-start", "1.0", "--eps-end", "0.1", "--algo", "dqn"]
ZOO_QRDQN_CARTPOLE = [  # rl-baselines3-zoo hyperparams/qrdqn.yml, CartPole-v1 (tuned)
    # The zoo collects 256 steps, then takes 128 gradient steps; the target it copies every 10
    # steps changes only after those, so once per 128 updates. Here: one update every 2 steps
    # (the same 128 updates per 256 steps, interleaved) and a copy every 256 steps.
    "--distributional", "qr", "--quantiles", "10", "--hidden", "256", "256", "--lr", "2.3e-3",
    "--batch-size", "64", "--buffer-size", "100000", "--learning-starts", "1000",
    "--gamma", "0.99", "--target-update-every", "256", "--train-every", "2",
    "--exploration-fraction", "0.16", "--eps-start", "1.0", "--eps-end", "0.04",
    "--algo", "dqn"]
PUBLISHED = [
    ("c51", "cartpole", "cartpole", 500_000, [*MEMBERS["c51"], *CLEANRL_C51]),
    ("c51", "acrobot", "gymnax:Acrobot-v1", 500_000, [*MEMBERS["c51"], *CLEANRL_C51]),
    ("qr", "acrobot", "gymnax:Acrobot-v1", 100_000, ZOO_QRDQN_ACROBOT),
    ("qr", "cartpole", "cartpole", 50_000, ZOO_QRDQN_CARTPOLE),
]


def commands(kind: str, out: Path) -> list[tuple[Path, list[str]]]:
    """(run folder, `npvdqn train` argv) of every run of `kind`."""
    runs = []
    if kind == "learning":
        for name, flags in MEMBERS.items():
            folder = out / "learning" / name
            runs.append((folder, ["train", "--env", "cartpole", *flags, *CLEANRL_C51,
                                  "--seeds", "2", "--steps", "200000", "--eval-every",
                                  "10000", "--out", str(folder), "--overwrite", "--quiet"]))
    else:
        for name, bed, env, steps, flags in PUBLISHED:
            folder = out / "published" / f"{name}-{bed}"
            runs.append((folder, ["train", "--env", env, *flags, "--seeds", "5", "--steps",
                                  str(steps), "--eval-every", "10000", "--out", str(folder),
                                  "--overwrite", "--quiet"]))
    return runs


def main(kind: Annotated[str, tyro.conf.Positional], out: Path = Path("runs/family"),
         dry_run: bool = False, rows: tuple[str, ...] = ()) -> None:
    """Run (or with --dry-run print) every run of `kind` (`learning` or `published`); `rows`
    keeps only the runs whose folder name is listed (`qr-cartpole`, `c51`, ...)."""
    if kind not in ("learning", "published"):
        print(f"family_published: invalid kind={kind!r}: allowed: learning, published",
              file=sys.stderr)
        sys.exit(2)
    runs = commands(kind, out)
    unknown = sorted(set(rows) - {folder.name for folder, _ in runs})
    if unknown:
        print(f"family_published: invalid rows={unknown[0]!r}: allowed: "
              f"{', '.join(folder.name for folder, _ in runs)}", file=sys.stderr)
        sys.exit(2)
    for folder, argv in runs:
        if rows and folder.name not in rows:
            continue
        print("npvdqn " + " ".join(argv), flush=True)
        if dry_run:
            continue
        subprocess.run([sys.executable, "-m", "npvdqn.cli", *argv], check=True)
        summary = json.loads((folder / "summary.json").read_text())
        print(f"{folder}: final greedy return {summary['final_eval_return_mean']:.1f} "
              f"(per seed {summary.get('final_eval_return_per_seed')})", flush=True)


if __name__ == "__main__":
    tyro.cli(main)
