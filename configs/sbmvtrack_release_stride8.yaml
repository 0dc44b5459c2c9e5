# sbmvtrack_release_stride8: the first release recipe with a stride-8 score map (`make release-model-stride8`).
# Everything is sbmvtrack_release_first's (the same inputs, widths, data, seed, steps and schedule) except the
# head's input: model.head_stride 8 (models/head.FineSearchInput, not in the paper) adds a spiking 1x1
# projection of the backbone's stride-8 search features to the upsampled stride-16 tokens, so the score map
# is 16x16 instead of 8x8 and a target of the usual size covers about 4x4 cells instead of 2x2.
# - Why: the one-step fit on photos stays below a box that stays put (docs/model_card.md), and the paper's
#   16x16 map from 256 px inputs costs 3.9x the release latency; this gets the map from the release inputs.
base: sbmvtrack_release_first.yaml
name: sbmvtrack_release_stride8
model:
  head_stride: 8
