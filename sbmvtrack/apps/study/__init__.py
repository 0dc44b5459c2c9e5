"""`sbmvtrack study`: the paper's ablations (Tables 2-6) at CPU scale, on the synthetic UAV benchmark.

A study is described by ``study.yaml`` in the ablation folder (configs/ablations/study.yaml): a recipe
(the demo's fixed-step tiny config), the variants (each = one ablation config's ``loss`` section merged on
the recipe, plus overrides) and the tables that list them. For every variant and seed it

1. trains the recipe for its fixed number of optimizer steps (1 torch thread, so the weights depend on the
   seed only, never on the machine's load), into ``OUTPUT/runs/<variant>/seed<k>/train``;
2. tracks the held-out **test** split of the synthetic benchmark (nothing in the study is chosen on it:
   the tracker setting is the demo's validation choice, the scaled lambda is a fixed gradient fraction);
3. scores it (success AUC, precision, success on the POC / FOC occlusion sequences) and estimates its
   energy from the measured firing rates, for the tiny model and for the full model at those rates;

and writes ``tables.md`` (one table per paper table, mean +- sample s.d. over seeds), ``study.json`` (strict
JSON: an undefined number is null) and ``power_accuracy.png``.

Every output is cached under its identity (sbmvtrack/apps/experiments.py): the data, the lambda calibration
(``ewsb_lambda.json``), and per (variant, seed) the training run, the test results and ``result.json``.
Each is reused only when the config (seeds included), the data manifest, the package version and, for
results, the checkpoint's hash are unchanged; otherwise it is rebuilt, with one line naming what changed
(``study.json`` records 'reused' or why under ``reuse``). An interrupted training resumes from its newest
checkpoint. A change of the tracker settings alone re-tests without retraining.

An ablation file contributes its ``loss`` section and its ``name``; its ``base`` must be the plan's
``full_model`` (the file is a loss change of that model), and any other key is refused naming the file.

Scaled lambda_EWSB: a few hundred CPU steps are too few for the paper's lambda_EWSB = 1 to move the rates
(its gradient is ~1e-4 of the tracking loss's), so the study also runs EWSB with lambda chosen such that,
at step 0 of one calibration run, ||grad(lambda L_EWSB)|| = ``ewsb_grad_fraction`` x ||grad(L_track)||
(gradients over the network's parameters, first training batch). Rows say which lambda they use.
"""
