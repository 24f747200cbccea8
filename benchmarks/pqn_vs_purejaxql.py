"""npvdqn's PQN (`--algo pqn`) against purejaxql's (`pqn_gymnax.py`, its `pqn_cartpole.yaml`)
on one gymnax environment, with the same settings: learning curves with 95% intervals over
the seeds, whether the intervals overlap at every evaluation, and whether the final returns
agree (the 95% interval of the difference of the final means holds 0).

    python benchmarks/pqn_vs_purejaxql.py --env CartPole-v1 --seeds 10 --out /tmp/pqn-cartpole
    python benchmarks/pqn_vs_purejaxql.py --env Acrobot-v1 --seeds 10 --out /tmp/pqn-acrobot

Both train `--steps` (default 491,520 = 240 updates of 32 envs × 64 steps, so that purejaxql's
test every 5% of its updates, 12 updates, falls on npvdqn's `eval_every` = 24,576 steps, 20
evaluations each) with every other setting the yaml's (npvdqn's `pqn_*` defaults are that
yaml). purejaxql runs in its own Python (`--purejaxql-python`, default
/work/peers/purejaxql-venv/bin/python) from a copy of its repository (`--purejaxql`), through
`benchmarks/purejaxql_pqn.py`. Each side evaluates as it does itself: npvdqn `--eval-episodes`
greedy episodes per seed (default 32), purejaxql its 128 greedy environments for one episode
length, the mean over the episodes they finish; the curves are compared at the steps where
both evaluated. Writes OUT/purejaxql.json (its curves, as soon as it is done), OUT/npvdqn (the
run folder), OUT/curves.json and OUT/curves.md (the table) and prints the table; `--reuse`
reads those runs back instead of training them again. Nothing is timed.
"""

from __future__ import annotations

import argparse
import json
import subprocess
from pathlib import Path

import numpy as np
from scipy import stats

import npvdqn

CHILD = Path(__file__).resolve().parent / "purejaxql_pqn.py"


def interval(values: np.ndarray) -> tuple[float, float, float]:
    """(mean, low, high): the t-interval at 95% over the seeds (axis 0)."""
    mean = float(values.mean())
    if len(values) < 2 or values.std() == 0:
        return mean, mean, mean
    half = float(stats.t.ppf(0.975, len(values) - 1) * stats.sem(values))
    return mean, mean - half, mean + half


def npvdqn_curves(env: str, *, steps: int, eval_every: int, seeds: int, seed: int,
                  eval_episodes: int, out: Path, reuse: bool) -> tuple[list[int], np.ndarray]:
    config = npvdqn.Config(algo="pqn", env=f"gymnax:{env}", seeds=seeds, seed=seed, steps=steps,
                           eval_every=eval_every, eval_episodes=eval_episodes)
    folder = out / "npvdqn"
    if reuse and (folder / "evals.csv").exists():
        run = npvdqn.read_run(folder)
        if run.config != config:
            raise SystemExit(f"{folder} was trained with another config; drop --reuse")
    else:
        run = npvdqn.train(config, out=folder, overwrite=True)
    table = run.evals.groupby(["step", "seed"])["return"].mean().unstack("seed")  # [E, S]
    return [int(s) for s in table.index], table.to_numpy().T


def purejaxql_curves(env: str, *, python: str, path: str, steps: int, seeds: int, seed: int,
                     out: Path, reuse: bool) -> tuple[list[int], np.ndarray, dict]:
    saved = out / "purejaxql.json"
    request = {"path": path, "env": env, "steps": steps, "seeds": seeds, "seed": seed}
    if reuse and saved.exists():
        result = json.loads(saved.read_text())
        if result.get("request") != request:
            raise SystemExit(f"{saved} was made with another request; drop --reuse")
        return result["steps"], np.asarray(result["returns"]), result["config"]
    proc = subprocess.run([python, str(CHILD), json.dumps(request)], capture_output=True,
                          text=True, check=False)
    if proc.returncode:
        raise SystemExit(f"purejaxql failed: {proc.stderr[-2000:]}")
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    saved.write_text(json.dumps({**result, "request": request}))
    return result["steps"], np.asarray(result["returns"]), result["config"]


def compare(steps: list[int], ours: np.ndarray, theirs: np.ndarray) -> dict:
    rows = []
    for e, step in enumerate(steps):
        a, b = interval(ours[:, e]), interval(theirs[:, e])
        rows.append({"step": step, "npvdqn": a, "purejaxql": b,
                     "overlap": bool(a[1] <= b[2] and b[1] <= a[2])})
    final_a, final_b = ours[:, -1], theirs[:, -1]
    difference = float(final_a.mean() - final_b.mean())
    welch = stats.ttest_ind(final_a, final_b, equal_var=False)
    low, high = welch.confidence_interval(0.95) if np.isfinite(welch.statistic) else (
        difference, difference)
    return {"rows": rows, "overlap_everywhere": all(r["overlap"] for r in rows),
            "final_difference": difference, "final_difference_ci": [float(low), float(high)],
            "final_agree": bool(low <= 0.0 <= high)}


def markdown(env: str, seeds: int, result: dict) -> str:
    lines = [f"{env}, {seeds} seeds: mean greedy return [95% interval]", "",
             "| step | npvdqn `--algo pqn` | purejaxql `pqn_gymnax.py` | overlap |",
             "| ---: | --- | --- | --- |"]
    for r in result["rows"]:
        a, b = r["npvdqn"], r["purejaxql"]
        lines.append(f"| {r['step']:,} | {a[0]:.1f} [{a[1]:.1f}, {a[2]:.1f}] | "
                     f"{b[0]:.1f} [{b[1]:.1f}, {b[2]:.1f}] | {'yes' if r['overlap'] else 'no'} |")
    low, high = result["final_difference_ci"]
    lines += ["", f"Intervals overlap at every evaluation: "
              f"{'yes' if result['overlap_everywhere'] else 'no'}. Final difference "
              f"(npvdqn − purejaxql) {result['final_difference']:.1f}, 95% interval "
              f"[{low:.1f}, {high:.1f}] (Welch): "
              f"{'agree' if result['final_agree'] else 'differ'}."]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="CartPole-v1", help="a gymnax id (both sides)")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=491_520)
    parser.add_argument("--eval-every", type=int, default=24_576)
    parser.add_argument("--eval-episodes", type=int, default=32)
    parser.add_argument("--purejaxql", default="/work/peers/purejaxql")
    parser.add_argument("--purejaxql-python", default="/work/peers/purejaxql-venv/bin/python")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--reuse", action="store_true",
                        help="read OUT's finished runs of the same settings instead of training")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    their_steps, theirs, their_config = purejaxql_curves(
        args.env, python=args.purejaxql_python, path=args.purejaxql, steps=args.steps,
        seeds=args.seeds, seed=args.seed, out=args.out, reuse=args.reuse)
    our_steps, ours = npvdqn_curves(args.env, steps=args.steps, eval_every=args.eval_every,
                                    seeds=args.seeds, seed=args.seed,
                                    eval_episodes=args.eval_episodes, out=args.out,
                                    reuse=args.reuse)
    common = sorted(set(our_steps) & set(their_steps))  # compared where both evaluated
    if not common:
        raise SystemExit(f"no evaluation at the same step: npvdqn {our_steps}, purejaxql "
                         f"{their_steps}; pick --steps and --eval-every to match")
    ours = ours[:, [our_steps.index(s) for s in common]]
    theirs = theirs[:, [their_steps.index(s) for s in common]]
    our_steps = common
    result = compare(our_steps, ours, theirs)
    (args.out / "curves.json").write_text(json.dumps(
        {"env": args.env, "seeds": args.seeds, "steps": our_steps, "npvdqn": ours.tolist(),
         "purejaxql": theirs.tolist(), "purejaxql_config": their_config, **result}, indent=1))
    table = markdown(args.env, args.seeds, result)
    (args.out / "curves.md").write_text(table + "\n")
    print(table)


if __name__ == "__main__":
    main()
