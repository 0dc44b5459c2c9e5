"""The trainer's own error: the command line's error boundary reports it as one line."""

from sbmvtrack.errors import SbmvtrackError


class TrainingError(SbmvtrackError, RuntimeError):
    """The run cannot go on (repeated non-finite steps, a broken data contract, a bad run directory)."""
