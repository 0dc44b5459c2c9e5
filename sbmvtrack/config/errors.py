"""The error of a malformed config file, override or plan."""

from __future__ import annotations

from sbmvtrack.errors import SbmvtrackError


class ConfigError(SbmvtrackError, ValueError):
    """A config file or override is malformed; the message names the key and the file."""

    def __init__(self, message: str, key: str | None = None, body: str | None = None) -> None:
        super().__init__(message)
        self.key = key  # dotted key of the bad value ('model.embed_dims[1]'), when there is one
        self.body = body  # the message without its source: "key 'train.epochs' must be >= 1, got -1"


def bad_value(source: str, key: str, reason: str) -> ConfigError:
    """The error of key ``key`` from ``source``: "<source>: key '<key>' <reason>"."""
    return ConfigError(f"{source}: key '{key}' {reason}", key, f"key '{key}' {reason}")
