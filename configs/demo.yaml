# The demo's recipe (`sbmvtrack demo`): the tiny config trained on the photo benchmark (real photographs,
# sbmvtrack/data/photo) and the synthetic generator, half of the pairs each. The synthetic targets alone
# can be found by colour; the photo sequences can only be solved by matching the template.
# Data: `sbmvtrack data photo data/photo` and `sbmvtrack data synth data/synthetic`.
base: sbmvtrack_tiny.yaml
data:
  datasets:
    - {name: synthetic_train, root: data/photo, split: train, ratio: 0.5}
    - {name: synthetic_train, root: data/synthetic, split: train, ratio: 0.5}
