"""The commands of ``sbmvtrack``, one module per group: data, train, evaluate (test / eval), track,
profile (profile / energy), export, demo and study.

Each command takes a frozen options dataclass (typed values, no argparse), prints its report, returns the
exit status and raises a :class:`sbmvtrack.foundation.errors.SbmvtrackError` subclass on a known failure. Parsing
and turning errors into ``error: ...`` lines are :mod:`sbmvtrack.cli`'s job alone.
"""
