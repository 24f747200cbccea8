"""JAX's Threefry hash lowered without its loop on CPU, for npvdqn's training programs only.

`jax.random` hashes with Threefry-2x32: five blocks of four rounds. On CPU JAX emits them as
an XLA while loop of five iterations (`use_rolled_loops=True`, a smaller program); on other
platforms as straight-line code. A training step draws keys and minibatch indices with several
small hashes, and on XLA's CPU runtime each iteration of each of those loops is a few
thunks of a few elements, run one after the other. The straight-line form computes the same
bits (the same integer operations in the same order: the keys, the minibatches and so every
number of a run are unchanged) with fewer, fused thunks. Measured on the 2-core machine of
issue 15 (CartPole, 20,000 steps, one XLA thread; `python benchmarks/threefry.py`): see the
README's speed section.

`unrolled_threefry()` swaps JAX's CPU rule for the straight-line one while a program is
lowered, and puts JAX's rule back after: npvdqn's training programs (the period program, the
seeds' starting states) get the straight-line form, and nothing else does (a user's own JAX
code, PureJaxRL timed by `npvdqn bench`). It uses JAX internals (`jax._src`); where they are
not as expected (another JAX version) it does nothing, and the program is lowered with JAX's
own rule — the same numbers, only slower.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from functools import partial


def _internals():
    """(CPU lowering table, the Threefry primitive, the straight-line rule), or None."""
    try:
        from jax._src.interpreters import mlir
        from jax._src.random import threefry2x32 as threefry

        table = mlir._platform_specific_lowerings["cpu"]
        primitive = threefry.threefry2x32_p
        rule = mlir.lower_fun(partial(threefry._threefry2x32_lowering, use_rolled_loops=False),
                              multiple_results=True)
        entry = mlir.LoweringRuleEntry(rule, True)
    except (ImportError, AttributeError, KeyError, TypeError):
        return None
    if primitive not in table:
        return None
    return table, primitive, entry


@contextlib.contextmanager
def unrolled_threefry() -> Iterator[bool]:
    """Lower Threefry as straight-line code on CPU inside the block; yields whether it could."""
    found = _internals()
    if found is None:
        yield False
        return
    table, primitive, entry = found
    jax_rule = table[primitive]
    table[primitive] = entry
    try:
        yield True
    finally:
        table[primitive] = jax_rule
