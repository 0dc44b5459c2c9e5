"""Analysis of finished runs: OPE metrics, the scoring of result folders, reports, plots and energy.

Nothing here runs a tracker (that is :mod:`sbmvtrack.evaluation`); this package reads the result files
a run wrote. :mod:`sbmvtrack.analysis.metrics` imports only numpy.
"""
