# Both targets create .venv at the repo root when it is missing.
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.sbmvtrack-installed

.PHONY: demo demo-scratch demo-long readme-demo study publish-study test test-lowisa lint bench clean release-model release-model-stage2 release-model-debian release-model-stride8 release-model-first release-model-seed43 release-model-tune release-photo-data release-model-tune-photo ship-release save-release-run

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	# torch first, pinned (the package itself allows torch>=2.4,<3), so nothing can pull a CUDA build.
	$(PY) -m pip install -q torch==2.13.0
	# The contrib build (same cv2 plus the classic trackers) cannot sit beside the plain one.
	$(PY) -m pip uninstall -y -q opencv-python-headless 2>/dev/null || true
	$(PY) -m pip install -q -e ".[dev,onnx,photos]"
	touch $(STAMP)

# torch's kernels of an AVX2 host (a no-op there). Tracking figures change with the kernels (a last-bit
# difference flips a spike and moves a box: up to 9.5 AUC between AVX2 and AVX-512, docs/model_card.md), so
# every job whose figures are published (the demos, the study, the release trainings) runs under this cap and
# gives the same tables and weights on either host (an Intel AMX host under it is unmeasured).
AVX2_KERNELS := ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2 MKL_ENABLE_INSTRUCTIONS=AVX2

# Writes only under runs/demo/ (the report is runs/demo/report/summary.md).
demo: $(STAMP)
	$(AVX2_KERNELS) $(VENV)/bin/sbmvtrack demo --output runs/demo

# The demo with the tiny network trained here from scratch (500 steps) beside the shipped tracker; writes only
# under runs/demo_scratch/.
demo-scratch: $(STAMP)
	$(AVX2_KERNELS) $(VENV)/bin/sbmvtrack demo --from-scratch --output runs/demo_scratch

# The demo recipe trained 8x its steps (4000, seed 42; about 50 minutes of training on 2 cores), with the same
# data, sweep and report; writes only under runs/demo_long/ (report: runs/demo_long/x8/seed42/report/).
demo-long: $(STAMP)
	$(AVX2_KERNELS) $(PY) benchmarks/bench_demo_seeds.py --seeds 42 --scale 8 --output runs/demo_long

# Maintainers: publish the measured table of the demo into README.md (and docs/demo/success.png). It reuses
# a finished runs/demo (keeping that run's phase times), else runs the demo first.
readme-demo: $(STAMP)
	$(AVX2_KERNELS) $(VENV)/bin/sbmvtrack demo --output runs/demo --readme README.md

# The CPU-scale ablation study (configs/ablations/study.yaml; ~1 h on 2 cores); writes only under runs/study/.
study: $(STAMP)
	$(AVX2_KERNELS) $(VENV)/bin/sbmvtrack study configs/ablations --output runs/study --seeds 2 --jobs 2

# Maintainers: publish a finished study's tables, JSON and plot into docs/study/.
publish-study:
	test -f runs/study/study.json || { echo "no finished study in runs/study: run 'make study' first"; exit 2; }
	cp runs/study/tables.md runs/study/study.json runs/study/power_accuracy.png runs/study/ewsb_lambda.json docs/study/

# The release model's training (configs/sbmvtrack_release.yaml; docs/model_card.md): one torch thread, deterministic
# in steps, resumable; stop it at any time (Ctrl-C saves a checkpoint) and run again. While a run spans sessions
# its checkpoint is committed in release/ (make save-release-run) and a fresh runs/release continues from it;
# once finished, release/ keeps its log and summary only, so a fresh clone trains from scratch.
# It reads three Debian packages (a maintainer's machine only; make demo and make test never read them):
#   apt-get install plasma-workspace-wallpapers mate-backgrounds opencv-doc
RELEASE_RUN := runs/release
# $(call release_training,<config>,<run folder>,<committed folder>): one torch thread, resumable; a run folder
# without checkpoints starts from the committed resumable checkpoint and log, when there are any. Every
# release run was trained on an AVX2 host or under its kernels (AVX2_KERNELS, top): an AVX-512 host computes
# the same weights bit for bit (docs/model_card.md, tenth session), so a run continues alike on either.
define release_training
	@if [ ! -d $(2)/checkpoints ] && ls $(3)/checkpoints/ckpt_*.pt >/dev/null 2>&1; then \
		mkdir -p $(2) && cp -r $(3)/checkpoints $(3)/train_log.jsonl $(2)/ && \
		echo "continuing the committed run ($(3)/checkpoints)"; fi
	$(AVX2_KERNELS) $(VENV)/bin/sbmvtrack train $(1) --output $(2) --threads 1 --resume
endef
release-model: $(STAMP)
	$(call release_training,configs/sbmvtrack_release.yaml,$(RELEASE_RUN),release)

# The shipped recipe with a second seed (train.seed=43), for the seed spread of docs/model_card.md; its log is
# in release/seed43/. Its checkpoints are not committed (20 MB each, against about 1.7 CPU hours for its first
# 4000 steps): it continues from runs/release_seed43 where that folder is kept, and starts from scratch elsewhere.
RELEASE_SEED43_RUN := runs/release_seed43
release-model-seed43: $(STAMP)
	$(call release_training,configs/sbmvtrack_release.yaml --set train.seed=43,$(RELEASE_SEED43_RUN),release/seed43)

# The first release recipe (configs/sbmvtrack_release_first.yaml): the release network at a stride-16 map,
# trained on the 7 training photos and dead leaves only (no Debian package); finished, its log is in
# release/first/, so this trains it from scratch (about 4.5 CPU hours).
RELEASE_FIRST_RUN := runs/release_first
release-model-first: $(STAMP)
	$(call release_training,configs/sbmvtrack_release_first.yaml,$(RELEASE_FIRST_RUN),release/first)

# The first recipe's second stage (configs/sbmvtrack_release_stage2.yaml, docs/model_card.md): 3000 more steps
# from the finished runs/release_first on collages of the Debian photographs.
RELEASE_STAGE2_RUN := runs/release_stage2
release-model-stage2: $(STAMP)
	test -f $(RELEASE_FIRST_RUN)/model_final.pt || { echo "no finished $(RELEASE_FIRST_RUN): run 'make release-model-first' first"; exit 2; }
	$(AVX2_KERNELS) $(VENV)/bin/sbmvtrack train configs/sbmvtrack_release_stage2.yaml --output $(RELEASE_STAGE2_RUN) --threads 1 --resume

# The first recipe with each lever alone, from scratch: the Debian photographs
# (configs/sbmvtrack_release_debian.yaml, about 8.5 CPU hours) and the stride-8 score map
# (configs/sbmvtrack_release_stride8.yaml); their partial checkpoints are in the git history (docs/model_card.md).
RELEASE_DEBIAN_RUN := runs/release_debian
release-model-debian: $(STAMP)
	$(call release_training,configs/sbmvtrack_release_debian.yaml,$(RELEASE_DEBIAN_RUN),release/debian)

RELEASE_STRIDE8_RUN := runs/release_stride8
release-model-stride8: $(STAMP)
	$(call release_training,configs/sbmvtrack_release_stride8.yaml,$(RELEASE_STRIDE8_RUN),release/stride8)

# A fine-tuning stage of the shipped weights (configs/sbmvtrack_release_tune.yaml, docs/model_card.md): 4000 steps at
# the release run's last learning rate, each lever of the stage a flag away, e.g.
#   make release-model-tune TUNE_RUN=runs/tune_neg TUNE_SET="--set data.negative_prob=0.2"
TUNE_RUN ?= runs/release_tune
TUNE_SET ?=
release-model-tune: $(STAMP)
	$(call release_training,configs/sbmvtrack_release_tune.yaml $(TUNE_SET),$(TUNE_RUN),release/tune)

# The tune stage with the photo benchmark's own training sequences as a third source
# (configs/sbmvtrack_release_tune_photo.yaml, seventeenth session), e.g.
#   make release-model-tune-photo TUNE_RUN=runs/tune_photo42 TUNE_SET="--set train.seed=42"
# release-photo-data writes those sequences: the demo's photo split (experiments.FULL.photo: 200 training
# sequences of the seven training photos), reused when already made.
RELEASE_PHOTO_DATA := runs/release_data/photo
release-photo-data: $(STAMP)
	$(PY) -c 'import sys, pathlib; from sbmvtrack.apps.experiments import FULL, synthetic_data; \
		synthetic_data(pathlib.Path(sys.argv[1]), FULL.photo)' $(RELEASE_PHOTO_DATA)
release-model-tune-photo: release-photo-data
	$(call release_training,configs/sbmvtrack_release_tune_photo.yaml $(TUNE_SET),$(TUNE_RUN),release/tune_photo)

# Maintainers: a release checkpoint as the shipped weights (sbmvtrack/weights/sbmvtrack_release.pt):
# SHIP=<checkpoint>, the one chosen on validation (docs/model_card.md), by default the newest; then pin the
# printed sha256 in sbmvtrack/models/pretrained.py. save-release-run commits the newest checkpoint and the
# log as the resumable run (release/), so that the next session continues it; SAVE_RUN=<run folder>
# SAVE_TO=<committed folder> for another run (SAVE_RUN=runs/release_debian SAVE_TO=release/debian).
RELEASE_NEWEST = $$(ls $(RELEASE_RUN)/checkpoints/ckpt_*.pt | sort | tail -1)
SHIP ?= $(RELEASE_NEWEST)
ship-release: $(STAMP)
	$(PY) -c 'import sys; from sbmvtrack.models.checkpoint import ship_weights; from sbmvtrack.models.pretrained import \
		file_sha256; p = ship_weights(sys.argv[1:]); print(p, file_sha256(p), p.stat().st_size, "bytes")' $(SHIP)

SAVE_RUN ?= $(RELEASE_RUN)
SAVE_TO ?= release
save-release-run:
	ls $(SAVE_RUN)/checkpoints/ckpt_*.pt >/dev/null || { echo "no checkpoint in $(SAVE_RUN)/checkpoints"; exit 2; }
	rm -rf $(SAVE_TO)/checkpoints && mkdir -p $(SAVE_TO)/checkpoints
	cp $$(ls $(SAVE_RUN)/checkpoints/ckpt_*.pt | sort | tail -1) $(SAVE_TO)/checkpoints/ && cp $(SAVE_RUN)/train_log.jsonl $(SAVE_TO)/

# Two pytest workers, one per core; a file's tests stay on one worker so that its module fixtures run once.
test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadfile

# The tests that compare numbers across kernels (batch sizes, layouts, memory formats, the fused network,
# the ONNX Runtime and compiled backends), again at the lower CPU dispatch level of tests/dispatch.py: what
# another CPU's kernels would compute, seen from this one. tests.lowisa sets that environment before Python
# starts. -k drops the profile tests (reports, parameter counts, latency: nothing compared across kernels,
# and minutes on scalar kernels); tests/tracking/test_video.py compares the command with its own backend,
# the same kernels on either side.
LOWISA_TESTS := tests/models tests/tracking/test_backends.py tests/training/test_scale.py
test-lowisa: $(STAMP)
	$(PY) -m tests.lowisa -q -n 2 --dist loadfile -k "not profile" $(LOWISA_TESTS)

lint: $(STAMP)
	$(VENV)/bin/ruff check sbmvtrack tests benchmarks

bench: $(STAMP)
	for f in benchmarks/*.py; do $(PY) $$f; done

clean:
	rm -rf runs build *.egg-info
