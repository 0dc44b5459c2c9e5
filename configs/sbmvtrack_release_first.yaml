# sbmvtrack_release_first: the first release recipe (`make release-model-first`), which the shipped
# sbmvtrack_release (configs/sbmvtrack_release.yaml) extends by two levers; the weights shipped until the
# twelfth session were trained with it (docs/model_card.md).
# - the tiny geometry (template 64 px, search 128 px, an 8x8 score map at stride 16, 2 + 1 blocks), with the
#   early stages widened from [8, 16] to [24, 48] channels, the smallest official E-SpikeFormer's (the
#   calibration runs of issue 33: width was the lever that moved real video)
# - trained from scratch (firing-band init) on procedural pairs only, drawn on the fly: dead-leaves scenes
#   and collages of the photo benchmark's *training* photos, where the target shares its surroundings'
#   statistics (sbmvtrack/data/procedural). The validation and test photos are never read.
# - 16 epochs x 1000 steps of 16 pairs, lr 2e-3 with a x0.1 drop at epoch 13; EWSB on, MVTM off (the
#   demo recipe's choices, see configs/sbmvtrack_tiny.yaml).
base: sbmvtrack_tiny.yaml
name: sbmvtrack_release_first
# the shipped network (sbmvtrack/foundation/config/schema.py, MODEL_PRESETS) at the tiny's stride-16 map
model: {preset: sbmvtrack_release, head_stride: 16}
data:
  datasets: []
  generators:
    - {name: dead_leaves, ratio: 0.5}
    - {name: photo_collage, ratio: 0.5}
  pairs_per_epoch: 16000
  num_workers: 0
train:
  epochs: 16
  lr_drop_epoch: 13
  warmup_epochs: 0.5
  ckpt_every_epochs: 1
  ckpt_every_minutes: 10.0
  keep_checkpoints: 2
  log_every: 50
