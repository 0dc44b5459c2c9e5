# sbmvtrack_release: the CPU tracker this project trains, pins and ships (`make release-model`; docs/model_card.md).
# It is the first stage's recipe (configs/sbmvtrack_release_first.yaml: the network widths, seed, steps and
# schedule) with the two levers of issue 33 that each lifted photo validation beyond the noise:
# - the photographs of sbmvtrack_release_debian: the collage half of the pairs cuts its scenes from the 7
#   training photos of the photo benchmark and 44 colour photographs (42 scenes) of Debian's
#   plasma-workspace-wallpapers, mate-backgrounds and opencv-doc packages (sbmvtrack/data/photo/debian.py,
#   licences there); the validation and test photos are never read (tests/data/test_debian_photos.py);
# - the stride-8 score map of sbmvtrack_release_stride8: the preset's head_stride 8 (a 16x16 map from the
#   64/128 px inputs, models/head.FineSearchInput).
base: sbmvtrack_release_first.yaml
name: sbmvtrack_release
model: {preset: sbmvtrack_release}  # the network, stated once: sbmvtrack/foundation/config/schema.py, MODEL_PRESETS
data:
  generators:
    - {name: dead_leaves, ratio: 0.5}
    - {name: photo_collage_debian, ratio: 0.5}
