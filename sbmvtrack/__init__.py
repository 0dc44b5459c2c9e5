"""SBMVTrack: a spiking single-object tracker. ``from sbmvtrack import Tracker`` (see sbmvtrack.tracking.api).

The public names load on first use, so ``import sbmvtrack`` stays free of torch: the command line sets
its thread and wait policy (sbmvtrack.foundation.runtime) before torch loads.
"""

from __future__ import annotations

__all__ = ["OpenCVTracker", "Tracker", "TrackerResult"]


def __getattr__(name: str):
    if name in __all__:
        from sbmvtrack.tracking import api

        return getattr(api, name)
    raise AttributeError(f"module 'sbmvtrack' has no attribute '{name}'")


def __dir__() -> list[str]:
    return sorted(list(globals()) + __all__)
