# SBMVTrack-S (paper): E-SpikeFormer-5.1M backbone, 128/256 inputs, T=1, D=4; every other setting is
# sbmvtrack.yaml's.
base: sbmvtrack.yaml
name: sbmvtrack_s
model:
  embed_dims: [32, 64, 128, 192]
