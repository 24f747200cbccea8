"""The persistent XLA compilation cache, which the CLI and the worker processes turn on."""

from __future__ import annotations

import os
from pathlib import Path

import jax


def enable_compilation_cache(path: str | Path | None = None) -> Path | None:
    """Keep compiled programs on disk, so a run of an already-seen config skips compiling.

    The folder is `path`, else $NPVDQN_JAX_CACHE, else ~/.cache/npvdqn/jax; the value `off`
    turns the cache off. Cached programs are keyed by JAX on the program and its versions,
    so the cache never changes a result.
    """
    choice = str(path or os.environ.get("NPVDQN_JAX_CACHE", Path.home() / ".cache/npvdqn/jax"))
    if choice == "off":
        return None
    jax.config.update("jax_compilation_cache_dir", choice)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return Path(choice)
