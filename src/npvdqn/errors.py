"""The errors a user's input or a run can raise, in one leaf module every layer may import.

None is a ValueError on purpose: the CLI parser (tyro) swallows ValueErrors into a panel, and
the CLI reports these in one line itself (field, value, what is allowed), with exit code 2.
"""

from __future__ import annotations


class ConfigError(Exception):
    """A config field holds a value that is not allowed; the message names field and range."""

    def __init__(self, field: str, value: object, allowed: str):
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"invalid {field}={value!r}: {allowed}")


class CheckpointError(Exception):
    """A saved agent cannot be loaded, resumed or used as asked; the message says why."""


class RunFolderError(Exception):
    """A run folder is missing, damaged or incomplete; the message names the folder and file."""


class DivergenceError(Exception):
    """Training produced a non-finite loss or Q value; the message names seed, step, metric."""


class WorkerLost(RuntimeError):
    """A process that trained some of the run's seeds ended or failed; the message says which
    and, from `npvdqn.train`, what was saved and how to resume."""


class Interrupted(KeyboardInterrupt):
    """Training was stopped by Ctrl-C; the message says what was saved and how to resume (a
    KeyboardInterrupt still, so that `except Exception` does not swallow it)."""


class DivergenceWarning(UserWarning):
    """Training produced a non-finite value and goes on (on_divergence="warn")."""
