"""Loading weights into a network by name: strict by default, and every difference named.

``load_state_dict(strict=False)`` returns what it skipped and leaves looking to the caller; a caller that
does not look has loaded a partial network without a word. Here a strict load (the default) raises
:class:`WeightsError` naming the missing, unexpected and wrongly shaped keys; a partial load has to be
asked for (``strict=False``) and returns the same names in a :class:`LoadReport`, also logged.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from torch import nn

from sbmvtrack.foundation.errors import SbmvtrackError

log = logging.getLogger(__name__)

SHOWN_KEYS = 5  # key names one message lists before "and K more"

Shapes = tuple[tuple[int, ...], tuple[int, ...]]  # (in the file, in the network)


class WeightsError(SbmvtrackError, RuntimeError):
    """Weights do not fit a network: the message names the keys (and where the weights came from)."""


def name_keys(keys: list[str], shown: int = SHOWN_KEYS) -> str:
    """'a, b, c and 4 more'."""
    more = f" and {len(keys) - shown} more" if len(keys) > shown else ""
    return ", ".join(keys[:shown]) + more


@dataclass
class LoadReport:
    """What a load left out. ``dropped``: keys of the file left out on purpose (a classifier the network
    does not have); they are no mismatch."""

    missing: list[str]
    unexpected: list[str]
    dropped: list[str] = field(default_factory=list)
    mismatched: dict[str, Shapes] = field(default_factory=dict)  # never loaded: a tensor cannot change shape
    total: int = 0  # tensors the network has

    @property
    def complete(self) -> bool:
        return not (self.missing or self.unexpected or self.mismatched)

    def describe(self) -> str:
        """One line: '2 missing: a, b; 1 unexpected: c', '' when complete."""
        parts = []
        if self.mismatched:
            key, (found, expected) = next(iter(self.mismatched.items()))
            parts.append(f"{len(self.mismatched)} of {self.total} tensors differ in shape, e.g. {key}: {found} in "
                         f"the file, {expected} here")
        if self.missing:
            parts.append(f"{len(self.missing)} missing: {name_keys(self.missing)}")
        if self.unexpected:
            parts.append(f"{len(self.unexpected)} unexpected: {name_keys(self.unexpected)}")
        return "; ".join(parts)


def compare_state(expected: Mapping[str, Any], found: Mapping[str, Any]) -> LoadReport:
    """Keys (and shapes) of ``found`` against those of ``expected`` (a network's ``state_dict()``)."""
    mismatched = {k: (tuple(found[k].shape), tuple(v.shape)) for k, v in expected.items()
                  if k in found and hasattr(found[k], "shape") and tuple(found[k].shape) != tuple(v.shape)}
    return LoadReport(missing=sorted(k for k in expected if k not in found),
                      unexpected=sorted(k for k in found if k not in expected),
                      mismatched=mismatched, total=len(expected))


def load_weights(module: nn.Module, state: Mapping[str, Any], strict: bool = True, source: str = "weights",
                 dropped: list[str] | None = None) -> LoadReport:
    """Load ``state`` into ``module`` by key name.

    ``strict`` (the default): every key must be there with its shape, and none more, or nothing is loaded
    and :class:`WeightsError` names the keys. ``strict=False``: the matching tensors load, the rest are
    reported (and logged) rather than raised. ``source`` names the weights in messages (a file path);
    ``dropped`` lists keys the caller removed on purpose, carried into the report.
    """
    report = compare_state(module.state_dict(), state)
    report.dropped = sorted(dropped or [])
    if strict and not report.complete:
        raise WeightsError(f"{source}: weights do not match the network ({report.describe()})")
    skip = set(report.unexpected) | set(report.mismatched)
    module.load_state_dict({k: v for k, v in state.items() if k not in skip}, strict=strict)
    if not report.complete:
        log.warning("partial load of %s: %s", source, report.describe())
    return report
