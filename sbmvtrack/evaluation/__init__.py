"""Running trackers over benchmarks: the resumable, parallel runner, the OpenCV baselines, result files
and one-step diagnostics. Scoring what they wrote is :mod:`sbmvtrack.analysis`."""
