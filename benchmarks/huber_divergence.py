"""Why QR-DQN fails CleanRL's c51.py CartPole settings: Huber-type losses diverge there.

    python benchmarks/huber_divergence.py [--steps 100000] \
        [--dqn PATH/dqn.py --python VENV/bin/python]

With CleanRL's c51.py CartPole settings (Adam 2.5e-4, batch 128, replay 10,000, an update
every 10 steps, a target copy every 500 steps — every 50 updates —, learning from step 10,000,
ε 1 → 0.05 over half the budget, MLP 120-84), one seed of each row below trains CartPole and
prints its mean Q of the taken actions at every tenth of the budget (train_log.csv's
`q_mean_long`; a discounted return of CartPole is at most 1/(1 − 0.99) = 100) and its final
greedy return:

- npvdqn DQN with the squared TD error (`--loss mse`, CleanRL's dqn.py loss),
- npvdqn DQN with the Huber loss (`--loss huber`, κ = 1),
- npvdqn QR-DQN (`--distributional qr`, the quantile Huber loss, κ = 1),
- npvdqn DQN with the Huber loss and a target copy every 5,000 steps (500 updates).

With `--dqn`, also PureJaxRL's own `dqn.py` (a copy outside this repository, run by
`--python`, a venv with gymnax 0.0.x, flashbax and chex) in the same settings (one
environment, an update every 10 steps), once with its squared error and once with
`optax.huber_loss` in its place. The copy is changed in a temporary folder, never in place:
its loss line (the Huber variant), `jax.tree_map` → `jax.tree.map` (removed from JAX 0.10),
and `import wandb` dropped (unused with wandb off); its metrics return the mean Q of the
taken actions.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import tyro
from family_published import CLEANRL_C51_FIELDS  # this script's folder

CLEANRL_C51 = dict(env="cartpole", seeds=1, **CLEANRL_C51_FIELDS)
ROWS = {"dqn mse": {}, "dqn huber": {"loss": "huber"}, "qr-dqn": {"distributional": "qr"},
        "dqn huber, target copy every 5,000": {"loss": "huber", "target_update_every": 5_000}}

CHILD = """
import json, sys
sys.path.insert(0, sys.argv[1])
import jax, numpy as np
import dqn
steps, loss = int(sys.argv[2]), sys.argv[3]
dqn.LOSS = loss
config = {"NUM_ENVS": 1, "BUFFER_SIZE": 10000, "BUFFER_BATCH_SIZE": 128,
          "TOTAL_TIMESTEPS": steps, "EPSILON_START": 1.0, "EPSILON_FINISH": 0.05,
          "EPSILON_ANNEAL_TIME": steps // 2, "TARGET_UPDATE_INTERVAL": 500, "LR": 2.5e-4,
          "LEARNING_STARTS": 10000, "TRAINING_INTERVAL": 10, "LR_LINEAR_DECAY": False,
          "GAMMA": 0.99, "TAU": 1.0, "ENV_NAME": "CartPole-v1", "SEED": 0, "NUM_SEEDS": 1,
          "WANDB_MODE": "disabled"}
metrics = jax.jit(dqn.make_train(config))(jax.random.PRNGKey(0))["metrics"]
q, t, ret = (np.asarray(metrics[k]) for k in ("q_mean", "timesteps", "returns"))
rows = []
for point in range(steps // 10, steps + 1, steps // 10):
    i = int(np.searchsorted(t, point))
    window = q[max(0, i - 500):i]
    window = window[window != 0]  # steps without an update report 0
    rows.append([point, float(window.mean()) if len(window) else None])
print(json.dumps({"q": rows, "final_train_return": float(ret[-2000:].mean())}))
"""


def patched_copy(dqn: Path, folder: Path) -> None:
    """PureJaxRL's dqn.py in `folder`, changed as the module docstring lists."""
    text = dqn.read_text()
    loss = "return jnp.mean((chosen_action_qvals - target) ** 2)"
    edits = {
        loss: ("return (jnp.mean(optax.huber_loss(chosen_action_qvals, target)) if LOSS == "
               "'huber' else jnp.mean((chosen_action_qvals - target) ** 2)), "
               "chosen_action_qvals.mean()"),
        "loss, grads = jax.value_and_grad(_loss_fn)(train_state.params)":
            "(loss, q_mean), grads = jax.value_and_grad(_loss_fn, has_aux=True)"
            "(train_state.params)",
        "return train_state, loss\n": "return train_state, q_mean\n",
        '"loss": loss.mean(),': '"q_mean": loss.mean(),',
        "import wandb\n": "",
        "jax.tree_map": "jax.tree.map",
    }
    for old, new in edits.items():
        if old not in text:
            sys.exit(f"huber_divergence: {dqn} has no line {old.strip()!r}: not PureJaxRL's "
                     "dqn.py at the commit this script was written for")
        text = text.replace(old, new, 1 if old.startswith("return train_state") else -1)
    (folder / "dqn.py").write_text("LOSS = 'mse'\nwandb = None\n" + text)
    wrappers = dqn.with_name("wrappers.py")
    if wrappers.exists():
        (folder / "wrappers.py").write_text(wrappers.read_text())


def npvdqn_row(fields: dict, steps: int, folder: Path) -> dict:
    import npvdqn

    config = npvdqn.Config(**{**CLEANRL_C51, **fields, "steps": steps,
                              "eval_every": steps // 10, "eval_episodes": 10})
    result = npvdqn.train(config, out=folder, workers=1)
    with open(folder / "train_log.csv") as f:
        log = [row for row in csv.DictReader(f) if row["q_mean_long"]]
    q = [[point, next((float(row["q_mean_long"]) for row in reversed(log)
                       if int(row["step"]) <= point), None)]
         for point in range(steps // 10, steps + 1, steps // 10)]
    return {"q": q, "final_greedy_return": result.summary["final_eval_return_mean"]}


def main(steps: int = 100_000, dqn: Path | None = None, python: str = sys.executable) -> None:
    """Train every row one seed `steps` steps and print its Q and final return."""
    found = {}
    with tempfile.TemporaryDirectory() as tmp:
        for index, (name, fields) in enumerate(ROWS.items()):
            found[f"npvdqn {name}"] = npvdqn_row(fields, steps, Path(tmp) / f"run{index}")
            print(name, json.dumps(found[f"npvdqn {name}"]), flush=True)
        if dqn is not None:
            patched_copy(Path(dqn), Path(tmp))
            for loss in ("mse", "huber"):
                done = subprocess.run([python, "-c", CHILD, tmp, str(steps), loss],
                                      capture_output=True, text=True)
                if done.returncode != 0:
                    sys.exit(f"huber_divergence: PureJaxRL's dqn.py failed:\n"
                             f"{done.stderr[-2000:]}")
                found[f"purejaxrl dqn {loss}"] = json.loads(done.stdout.splitlines()[-1])
                print(f"purejaxrl dqn {loss}", json.dumps(found[f"purejaxrl dqn {loss}"]),
                      flush=True)
    points = [point for point, _ in next(iter(found.values()))["q"]]
    print("\nfinal return: npvdqn's greedy evaluation; PureJaxRL's training episodes of its "
          "last 2,000 steps")
    print("\n| row | " + " | ".join(f"Q at {p:,}" for p in points) + " | final return |")
    print("|---|" + "---|" * (len(points) + 1))
    for name, row in found.items():
        qs = " | ".join("-" if q is None else f"{q:,.1f}" for _, q in row["q"])
        final = row.get("final_greedy_return", row.get("final_train_return"))
        print(f"| {name} | {qs} | {final:.1f} |")


if __name__ == "__main__":
    tyro.cli(main)
