"""The base of every known error: one whose message names the file, line, key or option at fault.

The command line (:mod:`sbmvtrack.cli`) prints such an error as one ``error: ...`` line with exit
status 2; any other exception is a bug and gets a crash log. Each package defines its own subclasses
(``ConfigError``, ``CheckpointError``, ...), keeping a builtin base (ValueError, OSError, ...) so that
library callers can catch them either way.
"""

from __future__ import annotations


class SbmvtrackError(Exception):
    """A known error: the message is the whole story."""


class UsageError(SbmvtrackError, ValueError):
    """A command's options that do not go together (e.g. ``--dataset`` without ``--root``)."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C, with what the interrupted command leaves behind (printed instead of 'interrupted')."""


class TrainingError(SbmvtrackError, RuntimeError):
    """The run cannot go on (repeated non-finite steps, a broken data contract, a bad run directory)."""


class ConfigError(SbmvtrackError, ValueError):
    """A config file or override is malformed; the message names the key and the file."""

    def __init__(self, message: str, key: str | None = None, body: str | None = None) -> None:
        super().__init__(message)
        self.key = key  # dotted key of the bad value ('model.embed_dims[1]'), when there is one
        self.body = body  # the message without its source: "key 'train.epochs' must be >= 1, got -1"


def bad_value(source: str, key: str, reason: str) -> ConfigError:
    """The error of key ``key`` from ``source``: "<source>: key '<key>' <reason>"."""
    return ConfigError(f"{source}: key '{key}' {reason}", key, f"key '{key}' {reason}")
