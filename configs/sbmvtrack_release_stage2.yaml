# sbmvtrack_release_first, stage 2 (`make release-model-stage2`, after `make release-model-first`): the
# finished first release run (runs/release_first, step 16000) trained on for 3 epochs x 1000 steps with far
# more photographs. The collage
# half of the pairs now cuts its scenes from the 7 training photos of the photo benchmark and 44 colour
# photographs (42 scenes) of Debian's plasma-workspace-wallpapers, mate-backgrounds and opencv-doc
# packages (sbmvtrack/data/photo/debian.py, licences there); everything else is stage 1's. The lever: on
# its 7 training photos the release model matches CSRT, on unseen photos it is 6 AUC below
# (docs/model_card.md), so the photos it learns from are too few.
# - lr 6e-4 (0.3x stage 1's) for 2 epochs, then x0.1; a fresh optimizer (train.init_from).
# - The validation and test photos are never read (tests/data/test_procedural.py).
base: sbmvtrack_release_first.yaml
name: sbmvtrack_release_stage2
data:
  generators:
    - {name: dead_leaves, ratio: 0.5}
    - {name: photo_collage_debian, ratio: 0.5}
train:
  init_from: runs/release_first
  epochs: 3
  lr_head: 6.0e-4
  lr_backbone: 6.0e-4
  lr_drop_epoch: 2
  warmup_epochs: 0.1
