# SBMVTrack (paper): E-SpikeFormer-10M backbone, 128/256 inputs, T=1, D=4.
# Datasets: roots come from a user paths file (`--paths FILE`, see sbmvtrack/foundation/paths.py) or `--set`.
name: sbmvtrack
# The network: registered tracker sbmvtrack, stated once in sbmvtrack/foundation/config/schema.py (MODEL_PRESETS: the
# ModelConfig defaults, each key explained there); a model key given beside `preset` overrides it. Every key
# is written out in a run's config.yaml.
model: {preset: sbmvtrack}
loss:
  tracking: {giou_weight: 2.0, l1_weight: 5.0, focal_alpha: 2.0, focal_beta: 4.0, heatmap_min_overlap: 0.7}
  ewsb: {mode: full, weight: 1.0, r_tar: 0.12, lambda_budget: 1.0, lambda_sat: 0.5, tau_sat: 0.9, alpha: 10.0}
  mvtm: {mode: both, weight: 1.0, lambda_con: 0.5, mask_ratio: 0.3, mask_block: 16, search_mask: cox}
data:
  datasets:
    - {name: lasot, ratio: 1.0, split: train}
    # GOT-10k vottrain: the 7086 training sequences OSTrack's configs train on (the VOT-excluded
    # 1000 and the 1249 votval sequences left out); 'train' would read all 9335.
    - {name: got10k, ratio: 1.0, split: vottrain}
    - {name: coco, ratio: 1.0, split: train2017}
    - {name: trackingnet, ratio: 1.0, chunks: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11]}
  pairs_per_epoch: 60000
  max_gap: 200
  scale_jitter: 0.25
  center_jitter: 3.0
  num_workers: 8
train:
  batch_size: 16
  epochs: 300
  lr_head: 6.0e-4
  lr_backbone: 6.0e-5
  weight_decay: 1.0e-4
  warmup_epochs: 5
  lr_drop_epoch: 240
  lr_gamma: 0.1
  grad_clip: 0.1
  amp: bf16
tracker:
  update_interval: 25
  update_threshold: 0.7
energy: {e_mac_pj: 4.6, e_ac_pj: 0.9}
