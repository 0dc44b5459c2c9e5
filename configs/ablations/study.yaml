# The CPU-scale ablation study: `sbmvtrack study configs/ablations --output runs/study --seeds 2`.
# Every variant trains `recipe` (the demo's fixed-step tiny recipe) with the `loss` section of one
# ablation config of this folder merged on top (only that file's own `loss` keys: the recipe's model,
# data and schedule stay), then `set` overrides; then it is tested on the held-out synthetic test split.
# An ablation file's `base` must be `full_model` below and its `name` names the runs; any other key is
# refused. Every key of this plan is checked; outputs are reused only while their identity is unchanged.
recipe: ../sbmvtrack_tiny.yaml
# The full model whose energy is estimated at each variant's measured (tiny) rates.
full_model: ../sbmvtrack.yaml
# Overrides of every variant. 300 optimizer steps instead of the demo's 500 (5 epochs x 60 steps, the
# same schedule shape): the study trains ~50 runs on a 2-core CPU.
set: ["data.pairs_per_epoch=960"]
# tracker.size_update_rate: the value the demo chose on its validation split (never on test).
tracker_set: ["tracker.size_update_rate=0.5"]
# The scaled lambda_EWSB: at step 0 of the calibration run (ewsb_only.yaml, seed 0, first batch) the
# gradient norm of lambda * L_EWSB is this fraction of the tracking loss's (a fixed choice, not tuned).
ewsb_grad_fraction: 0.1
# Variants: `config` (a file of this folder), `ewsb_lambda` (paper: the config's own loss.ewsb.weight;
# scaled: the calibrated one), `set` (extra overrides) and `seeds` (at least this many seeds, whatever
# --seeds says: the rows the claims rest on get more). A table row names a variant, so tables that share
# a row share its runs.
variants:  # in the order they run (the ones the issue's claims rest on first)
  baseline: {config: baseline.yaml, seeds: 4}
  ewsb: {config: ewsb_only.yaml, ewsb_lambda: scaled, seeds: 4}
  ewsb_paper: {config: ewsb_only.yaml, ewsb_lambda: paper}
  mvtm: {config: mvtm_only.yaml, seeds: 4}
  rtar_0.08: {config: rtar_0.08.yaml, ewsb_lambda: scaled}
  rtar_0.16: {config: rtar_0.16.yaml, ewsb_lambda: scaled}
  mvtm_stopgrad: {config: mvtm_only.yaml, set: ["loss.mvtm.stop_grad=both"]}
  ewsb_mvtm: {config: ewsb_only.yaml, ewsb_lambda: scaled, set: ["loss.mvtm.mode=both"]}
  budget_unweighted: {config: budget_unweighted.yaml, ewsb_lambda: scaled}
  budget_weighted_nosat: {config: budget_weighted_nosat.yaml, ewsb_lambda: scaled}
  rtar_0.10: {config: rtar_0.10.yaml, ewsb_lambda: scaled}
  rtar_0.14: {config: rtar_0.14.yaml, ewsb_lambda: scaled}
  lambda_con_0.1: {config: lambda_con_0.1.yaml}
  lambda_con_1.5: {config: lambda_con_1.5.yaml}
tables:
  - name: components
    title: "Table 2: EWSB and MVTM"
    rows:
      - [baseline, baseline]
      - ["EWSB, paper lambda", ewsb_paper]
      - ["EWSB, scaled lambda", ewsb]
      - [MVTM, mvtm]
      - ["MVTM, stop-gradient (both)", mvtm_stopgrad]
      - ["EWSB (scaled lambda) + MVTM", ewsb_mvtm]
  - name: budget
    title: "Table 3: spike budget form (scaled lambda, no MVTM)"
    rows:
      - [baseline, baseline]
      - ["unweighted budget", budget_unweighted]
      - ["energy-weighted budget, no saturation", budget_weighted_nosat]
      - [EWSB, ewsb]
  - name: r_tar
    title: "Table 4: target rate r_tar (full EWSB, scaled lambda, no MVTM)"
    rows:
      - ["0.08", rtar_0.08]
      - ["0.10", rtar_0.10]
      - ["0.12", ewsb]
      - ["0.14", rtar_0.14]
      - ["0.16", rtar_0.16]
  - name: lambda_con
    title: "Table 6: lambda_con (MVTM rec + con, no EWSB)"
    rows:
      - ["0.1", lambda_con_0.1]
      - ["0.5", mvtm]
      - ["1.5", lambda_con_1.5]
