"""The arithmetic of a timed run: the network's products per step, the updates a run makes,
its useful floating-point operations, the measured matrix-multiply rate of those products (in
fresh processes with the row's thread flags), and the share of it a row reaches."""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time

import numpy as np

from npvdqn.config import Config
from npvdqn.core.schedules import learns_at
from npvdqn.jobs.bench.cases import BEDS
from npvdqn.runners import one_thread_environment
from npvdqn.runners.parallel import available_cores
from npvdqn.runners.threads import one_xla_thread, pin_threads


def product_shapes(obs_size: int, hidden: tuple[int, ...], outputs: int) -> list[tuple]:
    """(in, out) of each dense layer of the MLP."""
    sizes = [obs_size, *hidden, outputs]
    return list(zip(sizes[:-1], sizes[1:], strict=True))


def last_layer_outputs(config: Config, num_actions: int) -> int:
    """One head's outputs: an action value each, times the atoms (C51) or quantiles (QR-DQN)
    of a distributional head (a dueling head's value stream is not counted, as before)."""
    per_action = {"none": 1, "c51": config.atoms, "qr": config.quantiles}[config.distributional]
    return num_actions * per_action


def step_flops(config: Config, obs_size: int, num_actions: int) -> tuple[float, float]:
    """Useful matrix FLOPs (2·m·n·k per product) of one step: (acting only, with an update).

    Acting: a forward pass on one observation. An update: the target forward on the batch,
    the online forward on the batch and its backward (weight gradients of every layer, input
    gradients of every layer but the first), for every network of the layout.
    """
    batch = config.batch_size
    outputs = last_layer_outputs(config, num_actions)
    if config.layout == "shared":
        networks = [product_shapes(obs_size, config.hidden, outputs * config.num_horizons)]
    else:
        networks = [product_shapes(obs_size, config.hidden, outputs)] * config.num_horizons
    act = update = 0.0
    for layers in networks:
        forward = sum(2 * n_in * n_out for n_in, n_out in layers)  # per sample
        act += forward
        input_grads = sum(2 * n_in * n_out for n_in, n_out in layers[1:])
        update += batch * (3 * forward + input_grads)
    return act, act + update


def updates_made(config: Config) -> int:
    """The gradient steps of one seed's whole run: the steps where `learns_at` says so."""
    return int(np.sum(learns_at(config, np.arange(config.steps))))


def useful_flops(config: Config, obs_size: int, num_actions: int) -> float:
    """Useful matrix FLOPs of one seed's whole run (an update where `learns_at` says so)."""
    act, with_update = step_flops(config, obs_size, num_actions)
    updates = updates_made(config)
    return (config.steps - updates) * act + updates * with_update


def achieved_gflops(config: Config, bed: str, sps: float) -> float:
    """GFLOP/s of a timed row: its steps/s (all seeds) times one seed's `useful_flops` per
    environment step."""
    return sps * useful_flops(config, *BEDS[bed]) / config.steps / 1e9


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


def matmul_child(core: int | None, obs_size: int, hidden: tuple[int, ...], num_actions: int,
                 *, batch: int, iterations: int) -> None:
    """In a fresh process: print matmul_rate with one XLA thread, as a training process runs;
    held to `core` as a worker is (None: the whole machine, as a one-process run)."""
    one_xla_thread()
    if core is not None:
        pin_threads({core})
    print(matmul_rate(obs_size, hidden, num_actions, batch=batch, iterations=iterations))


def matmul_peak(bed: str, hidden: tuple[int, ...], *, batch: int, processes: int,
                repetitions: int, iterations: int) -> dict:
    """GFLOP/s of the bed's network products over `processes` concurrent fresh processes (one
    per core when more than one, with the workers' XLA flags), summed; the median, min and max
    of `repetitions` such measurements, each with fresh processes."""
    obs_size, num_actions = BEDS[bed]
    cores = available_cores()
    env = one_thread_environment() if processes > 1 else dict(os.environ)
    rates = []
    for _ in range(repetitions):
        children = []
        for index in range(processes):
            core = cores[index % len(cores)] if processes > 1 else None
            code = (f"from npvdqn.jobs.bench.arithmetic import matmul_child; "
                    f"matmul_child({core!r}, {obs_size}, {tuple(hidden)}, {num_actions}, "
                    f"batch={batch}, iterations={iterations})")
            children.append(subprocess.Popen([sys.executable, "-c", code], env=env,
                                             stdout=subprocess.PIPE, text=True))
        rates.append(sum(float(child.communicate()[0].split()[-1]) for child in children) / 1e9)
    return {"bed": bed, "batch": batch, "processes": processes,
            "gflops": statistics.median(rates), "gflops_min": min(rates),
            "gflops_max": max(rates), "repetitions": repetitions}


def share_of_peak(gflops: float, peak_gflops: float) -> dict:
    """The fraction of the measured rate a row reaches; above 1 the rate was mismeasured (the
    row cannot outrun a loop of its own products), so the share is marked invalid."""
    fraction = gflops / peak_gflops
    return {"flops_fraction": fraction, "share_valid": fraction <= 1.0}


def format_share(fraction: float | None, valid: bool = True) -> str:
    """The "of peak" cell: a percentage, or a flag where the share is broken."""
    if fraction is None:
        return "-"
    return f"{fraction:.0%}" if valid else f"BROKEN ({fraction:.0%} > 100%)"
