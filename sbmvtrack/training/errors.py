"""The trainer's own error: the command line's error boundary reports it as one line."""


class TrainingError(RuntimeError):
    """The run cannot go on (repeated non-finite steps, a broken data contract, a bad run directory)."""
