# sbmvtrack_tiny: a small, fast CPU config for the tests and the demo (not a paper model).
# - widths [8, 16, 64, 96] (stem 4 ch; narrow where the resolution is high, which is where CPU time goes),
#   2 + 1 transformer blocks, 8 heads, head width 64 (64/32/16/8)
# - template 64 px, search 128 px: a 128x192 RPM canvas, 16 + 16 + 64 = 96 tokens, an 8x8 score map
# - about 0.7M parameters, 0.1 GMACs per frame
# - trained from scratch on the synthetic benchmark (firing-band init, model.firing_init), so the backbone
#   gets the head's learning rate; 5 epochs x 100 steps of 16 pairs
# Recipe choices for a few CPU minutes, each compared on the synthetic *validation* split (never on test):
# - head width 64: at 32 the last hidden layer has 4 channels of 5 spike levels, too coarse for the offset
#   and size maps (the size branch stayed at its prior);
# - data.scale_jitter 0.5 (paper 0.25): the size branch sees a wide range of target scales in the crop, so
#   the tracker recovers from a too-large or too-small search region instead of compounding it;
# - loss.tracking.regress_at target: GIoU / L1 read the box at the target's own cell (CenterNet), not at
#   the predicted peak, which early in training sits on wrong cells and inflates the size;
# - data.view_flip_prob 0: templates and search are flipped together only;
# - MVTM off: at this budget its loss collapses to ~0 within ~50 steps and it costs 1.7x per step, so the
#   same minutes buy more tracking steps (`sbmvtrack study` measures EWSB and MVTM at CPU scale). EWSB stays on.
# Data: `sbmvtrack data synth data/synthetic` writes data/synthetic/train (GOT-10k layout, read as
# dataset `synthetic_train` with root data/synthetic) and data/synthetic/test (UAV123 layout, dataset
# `synthetic`); the demo also writes a val split.
name: sbmvtrack_tiny
# The network (the widths, blocks, sizes above): registered tracker sbmvtrack_tiny, stated once in
# sbmvtrack/foundation/config/schema.py (MODEL_PRESETS); every key is written out in a run's config.yaml.
model: {preset: sbmvtrack_tiny}
loss:
  tracking: {regress_at: target}
  ewsb: {mode: full, r_tar: 0.12}
  mvtm: {mode: "off", lambda_con: 0.5, proj_hidden: 64, proj_dim: 32}
data:
  datasets:
    - {name: synthetic_train, root: data/synthetic, split: train, ratio: 1.0}
  pairs_per_epoch: 1600
  max_gap: 50
  scale_jitter: 0.5
  view_flip_prob: 0.0
  num_workers: 1
train:
  batch_size: 16
  epochs: 5
  lr_head: 2.0e-3
  lr_backbone: 2.0e-3
  weight_decay: 1.0e-4
  warmup_epochs: 0.1
  lr_drop_epoch: 4
  grad_clip: 0.1
  amp: "off"  # fp32: bf16 autocast ran this step at 0.29x on an AMX host (benchmarks/bench_demo.py)
  device: cpu
  ckpt_every_epochs: 1
  ckpt_every_minutes: 2.0
  log_every: 10
