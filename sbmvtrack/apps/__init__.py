"""The applications on top of the pipeline: the demo, the ablation study, the experiment steps they
share, and the profile report."""
