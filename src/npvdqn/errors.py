"""The errors a user's input can raise, in one leaf module every layer may import.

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
