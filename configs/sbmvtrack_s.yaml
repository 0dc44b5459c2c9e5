# SBMVTrack-S (paper): E-SpikeFormer-5.1M backbone, 128/256 inputs, T=1, D=4; every other setting is
# sbmvtrack.yaml's.
base: sbmvtrack.yaml
name: sbmvtrack_s
model: {preset: sbmvtrack_s}  # the network, stated once: sbmvtrack/foundation/config/schema.py, MODEL_PRESETS
