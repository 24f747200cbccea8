"""`npvdqn bench`: the project's DQN and NPV-DQN against the machine's limits and against SB3.

In one run on one machine it measures environment steps per second (all seeds together,
compile time apart, the median of several repeats) of DQN and NPV-DQN (separate networks and
shared trunk) on both test beds for 1 and 10 seeds, every case in one process and its 10
seeds also over one process per core; the machine's matrix-multiply rate for the network's
own shapes (a compiled loop of the forward and backward products of one minibatch), in one
process and in one process per core; the fraction of that rate the training achieves,
counting only the useful arithmetic; PureJaxRL's DQN when a copy of its `dqn.py` is given;
and, when the `bench` extra is installed, Stable-Baselines3's DQN on CartPole-v1 with the same
settings; then the ratios of steps/s between rows of this one round.

This process runs with one XLA thread (`npvdqn.runners.threads`), as a one-process
`npvdqn train` does; PureJaxRL is timed in it too, so both run with the same settings.

Settings as in issue 4: one update per step, replay 10,000, batch 32, MLP (120, 84), learning
from step 1,000, target copy every 500 steps, 20,000 steps per seed.
"""

from __future__ import annotations

import importlib.util
import json as json_lib
import os
import statistics
import subprocess
import sys
import time
import types

from npvdqn.cache import enable_compilation_cache
from npvdqn.config import Config
from npvdqn.runners import make_runner, one_thread_environment
from npvdqn.runners.parallel import available_cores, resolve_workers
from npvdqn.runners.threads import one_xla_thread

BEDS = {"cartpole": (4, 2), "gridworld": (4, 4)}  # observation size, number of actions
VARIANTS = {"dqn": dict(algo="dqn"), "npv": dict(algo="npv", layout="separate"),
            "npv-shared": dict(algo="npv", layout="shared")}
# The DQN family's cost (gridworld, 10 seeds): heads H = 1, 2, 3, 5 in both layouts, and
# each DQN variant on NPV-DQN's two heads.
FAMILY = {
    **{f"H={h} {layout}": dict(algo="dqn" if h == 1 else "npv", layout=layout,
                               gamma_short=(0.9, 0.8, 0.7, 0.6)[: h - 1] or (0.7,))
       for h in (1, 2, 3, 5) for layout in ("separate", "shared")},
    "npv per": dict(algo="npv", per=True),
    "npv n-step 3": dict(algo="npv", n_step=3),
    "npv dueling": dict(algo="npv", dueling=True),
}


def product_shapes(obs_size: int, hidden: tuple[int, ...], outputs: int) -> list[tuple]:
    """(in, out) of each dense layer of the MLP."""
    sizes = [obs_size, *hidden, outputs]
    return list(zip(sizes[:-1], sizes[1:], strict=True))


def step_flops(config: Config, obs_size: int, num_actions: int) -> tuple[float, float]:
    """Useful matrix FLOPs (2·m·n·k per product) of one step: (acting only, with an update).

    Acting: a forward pass on one observation. An update: the target forward on the batch,
    the online forward on the batch and its backward (weight gradients of every layer, input
    gradients of every layer but the first), for every network of the layout.
    """
    batch = config.batch_size
    if config.layout == "shared":
        networks = [product_shapes(obs_size, config.hidden, num_actions * config.num_horizons)]
    else:
        networks = [product_shapes(obs_size, config.hidden, num_actions)] * config.num_horizons
    act = update = 0.0
    for layers in networks:
        forward = sum(2 * n_in * n_out for n_in, n_out in layers)  # per sample
        act += forward
        input_grads = sum(2 * n_in * n_out for n_in, n_out in layers[1:])
        update += batch * (3 * forward + input_grads)
    return act, act + update


def useful_flops(config: Config, obs_size: int, num_actions: int) -> float:
    """Useful matrix FLOPs of one seed's whole run (updates from step learning_starts on)."""
    act, with_update = step_flops(config, obs_size, num_actions)
    updates = len(range(config.learning_starts - 1, config.steps, config.train_every))
    return (config.steps - updates) * act + updates * with_update


def matmul_rate(obs_size: int, hidden: tuple[int, ...], num_actions: int, *, batch: int = 32,
                iterations: int = 20_000, repeats: int = 3) -> float:
    """FLOP/s of a compiled loop of one minibatch's forward and backward products.

    Each iteration runs the products of `step_flops`'s online forward and backward pass on
    weights that the previous iteration changed, so nothing is hoisted out of the loop.
    """
    import jax
    import jax.numpy as jnp

    layers = product_shapes(obs_size, hidden, num_actions)
    keys = jax.random.split(jax.random.key(0), len(layers) + 1)
    weights = [jax.random.normal(k, shape, jnp.float32) * 0.1 for k, shape in zip(keys, layers,
                                                                                  strict=False)]
    x = jax.random.normal(keys[-1], (batch, obs_size), jnp.float32)

    def iteration(_, weights):
        activations = [x]
        for w in weights[:-1]:
            activations.append(jax.nn.relu(activations[-1] @ w))  # [B, n_out]
        grad = activations[-1] @ weights[-1]  # [B, A], stands in for dL/dq
        new = list(weights)
        for i in range(len(weights) - 1, -1, -1):
            new[i] = weights[i] - 1e-6 * (activations[i].T @ grad)  # [n_in, n_out]
            if i:
                grad = (grad @ weights[i].T) * (activations[i] > 0)  # [B, n_in]
        return new

    run = jax.jit(lambda w: jax.lax.fori_loop(0, iterations, iteration, w))
    jax.block_until_ready(run(weights))
    flops = iterations * batch * sum(
        2 * n_in * n_out * (3 if i else 2) for i, (n_in, n_out) in enumerate(layers))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(run(weights))
        times.append(time.perf_counter() - start)
    return flops / statistics.median(times)


def matmul_rate_processes(processes: int, obs_size: int, hidden: tuple[int, ...],
                          num_actions: int, iterations: int) -> float:
    """The summed matmul_rate of `processes` concurrent processes, one per core."""
    cores = available_cores()
    env = one_thread_environment()
    children = []
    for index in range(processes):
        code = (f"import os; os.sched_setaffinity(0, {{{cores[index % len(cores)]}}}); "
                f"from npvdqn.bench import matmul_rate; "
                f"print(matmul_rate({obs_size}, {tuple(hidden)}, {num_actions}, "
                f"iterations={iterations}))")
        children.append(subprocess.Popen([sys.executable, "-c", code], env=env,
                                         stdout=subprocess.PIPE, text=True))
    return sum(float(child.communicate()[0].split()[-1]) for child in children)


def time_project(config: Config, *, repeats: int, workers: int) -> dict:
    """Median steps/s of the config over `repeats` runs (compile apart), and its compile time."""
    rates, compiles = [], []
    for _ in range(repeats):
        _, timings = make_runner(config, workers=workers).run()
        rates.append(config.steps * config.seeds / timings["run_seconds"])
        compiles.append(timings["compile_seconds"])
    return {"sps": statistics.median(rates), "sps_min": min(rates), "sps_max": max(rates),
            "compile_seconds": compiles[0],
            "workers": resolve_workers(workers, config.seeds, config.seeds * config.steps)}


def time_sb3(steps: int, *, learning_starts: int, repeats: int) -> float | None:
    """Median steps/s of Stable-Baselines3 DQN on CartPole-v1, same settings; None without it."""
    try:
        import gymnasium as gym
        from stable_baselines3 import DQN
    except ImportError:
        return None
    rates = []
    for seed in range(repeats):
        model = DQN("MlpPolicy", gym.make("CartPole-v1"), learning_rate=1e-4,
                    buffer_size=10_000, learning_starts=learning_starts, batch_size=32,
                    train_freq=1, gradient_steps=1, target_update_interval=500,
                    policy_kwargs=dict(net_arch=[120, 84]), seed=seed, device="cpu")
        start = time.perf_counter()
        model.learn(total_timesteps=steps)
        rates.append(steps / (time.perf_counter() - start))
    return statistics.median(rates)


def purejaxrl_config(steps: int, *, learning_starts: int) -> dict:
    """PureJaxRL `dqn.py`'s config dict in the settings above: one environment per seed, one
    update per step, replay 10,000, batch 32, Adam 1e-4, a hard target copy every 500 steps,
    ε from 1 to 0.05 over half the steps (its network is already MLP (120, 84))."""
    return {"NUM_ENVS": 1, "BUFFER_SIZE": 10_000, "BUFFER_BATCH_SIZE": 32,
            "TOTAL_TIMESTEPS": steps, "EPSILON_START": 1.0, "EPSILON_FINISH": 0.05,
            "EPSILON_ANNEAL_TIME": steps // 2, "TARGET_UPDATE_INTERVAL": 500, "LR": 1e-4,
            "LEARNING_STARTS": learning_starts, "TRAINING_INTERVAL": 1,
            "LR_LINEAR_DECAY": False, "GAMMA": 0.99, "TAU": 1.0, "ENV_NAME": "CartPole-v1",
            "WANDB_MODE": "disabled"}


def load_purejaxrl(path: str) -> types.ModuleType:
    """PureJaxRL's `dqn.py` from a copy at `path` (not a dependency of npvdqn: it needs gymnax,
    flashbax and chex). Its unused `wandb` import gets an empty stand-in when wandb is not
    installed, and `jax.tree_map` (gone from JAX) is pointed at `jax.tree.map`."""
    import jax

    if not hasattr(jax, "tree_map"):
        jax.tree_map = jax.tree.map
    sys.modules.setdefault("wandb", types.ModuleType("wandb"))
    spec = importlib.util.spec_from_file_location("purejaxrl_dqn", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def time_purejaxrl(path: str, *, seeds: int, steps: int, learning_starts: int,
                   repeats: int) -> dict:
    """Median steps/s of PureJaxRL's DQN (`jax.jit(jax.vmap(train))(keys)`, as its `main`
    runs it) for `seeds` seeds in this process, and its compile time."""
    import jax

    train = load_purejaxrl(path).make_train(purejaxrl_config(steps,
                                                             learning_starts=learning_starts))
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    start = time.perf_counter()
    run = jax.jit(jax.vmap(train)).lower(keys).compile()
    compile_seconds = time.perf_counter() - start
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(run(keys))
        rates.append(steps * seeds / (time.perf_counter() - start))
    return {"sps": statistics.median(rates), "sps_min": min(rates), "sps_max": max(rates),
            "compile_seconds": compile_seconds}


def _load() -> list[float]:
    return list(os.getloadavg())


def bench(json: bool = False, quick: bool = False, steps: int = 20_000, repeats: int = 3,
          workers: int = 0, sb3_repeats: int = 1, family: bool = True,
          purejaxrl: str | None = None) -> dict:
    """Benchmark DQN and NPV-DQN against the machine's matmul rate, PureJaxRL and SB3.

    Every case runs in one process, and its 10-seed runs also over `workers` processes.

    Args:
        json: Print one JSON object instead of the table.
        quick: A smoke test (seconds): CartPole, 10 seeds, 2,000 steps, one repeat, no SB3.
        steps: Environment steps per seed of each timed run.
        repeats: Timed runs of each case; the median is reported.
        workers: Processes for the 10-seed runs (0: one per CPU core); 1-seed runs use one.
        sb3_repeats: Timed runs of Stable-Baselines3 (about 40 s each at 20,000 steps).
        family: Also time the DQN family on the gridworld, 10 seeds: H = 1, 2, 3, 5 heads in
            both layouts, prioritized replay, 3-step returns, dueling heads.
        purejaxrl: Path of a copy of PureJaxRL's `purejaxrl/dqn.py` (it needs gymnax,
            flashbax and chex): also time its DQN on CartPole, 1 and 10 seeds in one process.
    """
    enable_compilation_cache()
    one_xla_thread()  # before the first computation below (the matmul rate)
    learning_starts = 1_000
    beds, variants, seed_counts = tuple(BEDS), tuple(VARIANTS), (1, 10)
    iterations = 20_000
    family_cases = tuple(FAMILY) if family else ()
    if quick:
        steps, repeats, learning_starts, iterations = 2_000, 1, 500, 2_000
        beds, variants, seed_counts = ("cartpole",), ("dqn", "npv"), (10,)
        workers, sb3_repeats = 1, 0
        family_cases = ("H=3 separate",) if family else ()
    hidden = (120, 84)
    load_before = _load()
    # The processes of a 10-seed run over the workers, as time_project records it in each row
    # (a run of few steps in all trains in one process, runners.parallel.AUTO_MIN_TOTAL_STEPS).
    processes = resolve_workers(workers, 10, 10 * steps)
    peak_one = matmul_rate(4, hidden, 2, iterations=iterations)
    peak_all = (matmul_rate_processes(processes, 4, hidden, 2, iterations)
                if processes > 1 else peak_one)
    # (bed, variant, seeds, workers): 1 seed in one process; 10 seeds in one process and,
    # where that is more than one, over the worker processes.
    ten_seeds = (1, workers) if processes > 1 else (1,)
    cases = [(bed, variant, seeds, case_workers)
             for bed in beds for variant in variants for seeds in seed_counts
             for case_workers in ((1,) if seeds == 1 else ten_seeds)]
    cases += [("gridworld", name, 10, case_workers) for name in family_cases
              for case_workers in ten_seeds]
    rows = []
    for bed, variant, seeds, case_workers in cases:
        obs_size, num_actions = BEDS[bed]
        config = Config(env=bed, seeds=seeds, steps=steps, learning_starts=learning_starts,
                        eval_every=steps // 4 if quick else min(5_000, steps),
                        **(VARIANTS.get(variant) or FAMILY[variant]))
        timing = time_project(config, repeats=repeats, workers=case_workers)
        peak = peak_all if timing["workers"] > 1 else peak_one
        flops = useful_flops(config, obs_size, num_actions) / config.steps
        rows.append({"env": bed, "variant": variant, "seeds": seeds, **timing,
                     "gflops": timing["sps"] * flops / 1e9,
                     "flops_fraction": timing["sps"] * flops / peak})
    reference = []
    if purejaxrl:
        reference = [{"seeds": seeds, **time_purejaxrl(purejaxrl, seeds=seeds, steps=steps,
                                                       learning_starts=learning_starts,
                                                       repeats=repeats)}
                     for seeds in (1, 10)]
    sb3 = time_sb3(steps, learning_starts=learning_starts, repeats=sb3_repeats) \
        if sb3_repeats else None
    sb3_status = ("timed" if sb3 is not None else
                  "not asked (--sb3-repeats 0)" if not sb3_repeats else
                  "not installed (pip install -e '.[bench]')")

    def find(variant, seeds=10):
        return find_row(rows, variant, seeds, procs=processes)

    summary = {
        "npv_sps_10seeds": find("npv")["sps"],
        "dqn_sps_10seeds": find("dqn")["sps"],
        "sb3_sps": sb3,
        "sb3_status": sb3_status,
        "purejaxrl": reference,
        "ratios": same_round_ratios(rows, reference, sb3, processes=processes),
        "flops_fraction": find("npv")["flops_fraction"],
        "dqn_flops_fraction": find("dqn")["flops_fraction"],
        "matmul_gflops_1process": peak_one / 1e9,
        "matmul_gflops_all_processes": peak_all / 1e9,
        "processes": processes,
        "steps": steps, "repeats": repeats, "quick": quick,
        "load_before": load_before, "load_after": _load(),
        "cpu_count": len(available_cores()),
        "rows": rows,
    }
    if json:
        print(json_lib.dumps(summary))
    else:
        _print_table(summary, sb3)
    return summary


def find_row(rows: list[dict], variant: str, seeds: int, *, procs: int,
             env: str = "cartpole") -> dict | None:
    """The row of `variant` with `seeds` seeds over `procs` processes, or None."""
    return next((r for r in rows if (r["env"], r["variant"], r["seeds"], r["workers"]) ==
                 (env, variant, seeds, procs)), None)


def same_round_ratios(rows: list[dict], reference: list[dict], sb3: float | None, *,
                      processes: int) -> dict:
    """The issue's ratios of steps/s between rows of this one round (CartPole; `processes`
    the default for 10 seeds); a ratio whose rows were not timed is left out."""
    purejaxrl = {row["seeds"]: row["sps"] for row in reference}
    dqn_1 = find_row(rows, "dqn", 1, procs=1)
    npv_1 = find_row(rows, "npv", 1, procs=1)
    npv_10 = find_row(rows, "npv", 10, procs=processes)
    pairs = {
        "dqn_1seed / purejaxrl_1seed": (dqn_1, purejaxrl.get(1)),
        "npv_1seed / dqn_1seed": (npv_1, dqn_1 and dqn_1["sps"]),
        "npv_10seeds_workers / purejaxrl_10seeds": (npv_10, purejaxrl.get(10)),
        "npv_10seeds_workers / sb3": (npv_10, sb3),
    }
    return {name: row["sps"] / base for name, (row, base) in pairs.items() if row and base}


def _print_table(summary: dict, sb3: float | None) -> None:
    print(f"npvdqn bench: {summary['steps']:,} steps per seed, median of {summary['repeats']}, "
          f"{summary['cpu_count']} cores, load {summary['load_before'][0]:.2f} -> "
          f"{summary['load_after'][0]:.2f}")
    print(f"matmul rate, network shapes (32x4@4x120, 32x120@120x84, 32x84@84xA, fwd+bwd): "
          f"{summary['matmul_gflops_1process']:.1f} GFLOP/s in 1 process, "
          f"{summary['matmul_gflops_all_processes']:.1f} in {summary['processes']}")
    print("| bed | variant | seeds | procs | steps/s (range) | compile s | GFLOP/s | of peak "
          "| vs SB3 |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for r in summary["rows"]:
        ratio = f"{r['sps'] / sb3:.0f}x" if sb3 and r["env"] == "cartpole" else "-"
        print(f"| {r['env']} | {r['variant']} | {r['seeds']} | {r['workers']} | "
              f"{r['sps']:,.0f} ({r['sps_min']:,.0f}-{r['sps_max']:,.0f}) | "
              f"{r['compile_seconds']:.1f} | {r['gflops']:.1f} | {r['flops_fraction']:.0%} "
              f"| {ratio} |")
    for r in summary["purejaxrl"]:
        ratio = f"{r['sps'] / sb3:.0f}x" if sb3 else "-"
        print(f"| cartpole | PureJaxRL DQN | {r['seeds']} | 1 | {r['sps']:,.0f} "
              f"({r['sps_min']:,.0f}-{r['sps_max']:,.0f}) | {r['compile_seconds']:.1f} | - | - "
              f"| {ratio} |")
    if sb3:
        print(f"| cartpole | SB3 DQN (PyTorch) | 1 | 1 | {sb3:,.0f} | - | - | - | 1x |")
    else:
        print(f"SB3: {summary['sb3_status']}")
    if not summary["purejaxrl"]:
        print("PureJaxRL: not timed (--purejaxrl PATH/TO/purejaxrl/dqn.py)")
    for name, ratio in summary["ratios"].items():
        print(f"same-round ratio {name}: {ratio:.2f}")

