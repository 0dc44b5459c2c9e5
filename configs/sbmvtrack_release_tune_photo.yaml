# sbmvtrack_release_tune_photo: the tune stage (configs/sbmvtrack_release_tune.yaml, from step 14000) with the
# photo benchmark's own *training* sequences as a third source (seventeenth session; docs/model_card.md).
# The release data never tracked a sequence of the photo benchmark: its photographs enter only as collages,
# whose motion and sizes are the procedural generator's. Issue 33's fit figure is read on the benchmark's
# sequences, and its gap sits on large targets and aspect-ratio change (benchmarks/one_step_breakdown.py),
# which the collages rarely draw. The sequences are the demo's photo training split (200 sequences of the seven
# training photos, GOT-10k layout; `make release-photo-data` writes them, the validation and test photos are
# never read). Half of the search crops near the target, as in the shipped file's branches.
base: sbmvtrack_release_tune.yaml
name: sbmvtrack_release_tune_photo
data:
  datasets:
    - {name: synthetic_train, root: runs/release_data/photo, split: train, ratio: 1.0}
  generators:
    - {name: dead_leaves, ratio: 1.0}
    - {name: photo_collage_debian, ratio: 1.0}
  near_crop_prob: 0.5
  near_center_jitter: 1.0
