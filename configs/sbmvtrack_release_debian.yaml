# sbmvtrack_release_debian: the first release recipe from scratch on far more photographs
# (`make release-model-debian`). Everything is sbmvtrack_release_first's (the same network, seed, steps and
# schedule) except the collage half of the pairs, which cuts its scenes from the 7 training photos of the
# photo benchmark and 44 colour photographs (42 scenes) of Debian's plasma-workspace-wallpapers,
# mate-backgrounds and opencv-doc packages (generator photo_collage_debian; sbmvtrack/data/photo/debian.py,
# licences there), as stage 2 does (configs/sbmvtrack_release_stage2.yaml).
# - Why: stage 2, 3000 steps on these photos from the finished run, did not move photo validation
#   (docs/model_card.md); this tries the lever over the whole run, where the network learns its features.
# - The validation and test photos are never read (tests/data/test_debian_photos.py).
base: sbmvtrack_release_first.yaml
name: sbmvtrack_release_debian
data:
  generators:
    - {name: dead_leaves, ratio: 0.5}
    - {name: photo_collage_debian, ratio: 0.5}
