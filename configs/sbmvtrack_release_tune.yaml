# sbmvtrack_release_tune: a fine-tuning stage of the release run's step 14000 (`make release-model-tune`;
# docs/model_card.md, thirteenth session). Step 14000 of configs/sbmvtrack_release.yaml (the file shipped until
# the sixteenth session, kept as release/tune/start_s14000.pt; the file shipped since the seventeenth is a
# branch of it, configs/sbmvtrack_release_tune_photo.yaml) trained on at the last phase's learning rate (2e-4,
# a fresh optimizer, train.init_from), with the release data and schedule otherwise. Issue 33's fit target was
# not met because in one frame in five the score map's peak left a barely moving target for a distractor or a
# texture (the photo branch met it); the levers
# this stage measures, each alone and a flag away (`--set`):
# - data.negative_prob: DaSiamRPN's negative pairs (templates of another scene, an all-background score target),
#   so an object scores only where it matches the template;
# - data.center_jitter: the search crop's offset from the target (3.0 in the release recipe, up to +-1.5 target
#   sizes), against about 0.1 target sizes between two tracked frames;
# - data.near_crop_prob with data.near_center_jitter: a share of the search crops drawn near the target and
#   the rest at the recipe's wide offset (fourteenth session: 0.5 at 1.0).
# The validation and test photos are never read (tests/data/test_debian_photos.py).
base: sbmvtrack_release.yaml
name: sbmvtrack_release_tune
data:
  pairs_per_epoch: 8000  # 500 steps an epoch: a checkpoint, and a candidate, every 500 steps
train:
  init_from: release/tune/start_s14000.pt
  epochs: 8
  lr_head: 2.0e-4
  lr_backbone: 2.0e-4
  warmup_epochs: 0.1
  lr_drop_epoch: 8  # none: the stage stays at the rate the release run ended at
  keep_checkpoints: 0
