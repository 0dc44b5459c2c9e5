# sbmvtrack_release_debian_stride8: the two levers of issue 33 together (`make release-model-debian-stride8`),
# from scratch: the photographs of sbmvtrack_release_debian (7 training photos + 44 Debian colour photographs)
# and the stride-8 score map of sbmvtrack_release_stride8 (model.head_stride 8, a 16x16 map from the release
# inputs). Everything else (network widths, seed, steps, schedule) is sbmvtrack_release's.
# - Why: each lever alone lifted photo validation beyond the noise (docs/model_card.md: the Debian run at step
#   6000, the stride-8 run at step 2000); they act on different things (data, geometry).
base: sbmvtrack_release_debian.yaml
name: sbmvtrack_release_debian_stride8
model:
  head_stride: 8
