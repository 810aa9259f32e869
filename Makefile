# Two entry points (see README): `make app` and `make test`.
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: app test setup lint bench tune-set train-refiner train train-fast train-phase2 train-phase3 train-phase4 train-phase5 train-phase6 train-phase7 eval

setup:
	VENV=$(VENV) bash .ci/setup.sh

app: setup
	$(VENV)/bin/instr-app

test:
	VENV=$(VENV) bash .ci/setup.sh --browser
	$(VENV)/bin/ruff check instr app annotator tests benchmarks
	$(PY) -m pytest -q -p no:cacheprovider tests

bench:
	$(PY) benchmarks/bench_inference.py

# Model training in the background (model card, "Training"). The last run, `make train` (finished at
# step 4000 and not shipped: its six layers' mean scored below lite's three on training-split frames;
# run again, it resumes at step 4000 and stops at once): the lite_deep preset (lite with 6 decoder
# layers instead of 3), fine-tuned from the shipped lite weights, which fill every tensor but the
# three new decoder layers (layers 0-2 predict exactly what lite did at step 0), with lite's recipe
# (layer1/layer2 frozen, peak lr 1.5e-4, cosine over 4000 steps) on phase 5's 14,400 frames (phase
# 4's render and a fresh one, joined by symlinks in $(CACHE)/trainmix5), in $(CACHE)/runs/deep_p1.
# Why: phases 5-7 (more frames of the same generator, a higher lr with the early levels training, a
# broader generator) no longer lifted both held-out sets at lite's size.
# A run resumes from its own checkpoint; renders resume too (--resume), so an interrupted `make
# train` just runs again. Pre-rendered frames with fresh augmentation train 2x faster than rendering
# on the fly here (benchmarks/bench_training.py). `make train-phase7` ... `-phase2` are lite's runs.
CACHE ?= $(HOME)/.cache/instr
comma := ,
PHASE2_STEPS ?= 12000
PHASE3_STEPS ?= 8000
PHASE4_STEPS ?= 2600
PHASE5_STEPS ?= 3200
PHASE6_STEPS ?= 2200
PHASE7_STEPS ?= 1800
DEEP_STEPS ?= 4000
INIT3 = $(if $(wildcard $(CACHE)/runs/lite/last.pt),$(CACHE)/runs/lite/last.pt,assets/instr_lite.pt)
VAL_SET = test -d $(CACHE)/val/zed || ( $(VENV)/bin/instr render --out $(CACHE)/val --sensor rc_visard --surfaces 2 \
	--frames-per-surface 12 --seed 900 --split val && $(VENV)/bin/instr render --out $(CACHE)/val --sensor zed \
	--surfaces 2 --frames-per-surface 12 --seed 901 --split val )
# A training set at 320x240, one random camera per folder: $(call render320,NAME,CAMERAS,FRAMES,SEED,SPLIT).
render320 = $(VENV)/bin/instr render --out $(CACHE)/$(1) --random-cameras $(2) --surfaces 1 --frames-per-surface $(3) \
	--width 320 --height 240 --seed $(4) --split $(5) --workers 2 --resume
RENDER_P3 = $(subst --workers 2,--workers 1,$(call render320,trainset320,48,200,32,train))
RENDER_P4 = $(call render320,trainset320b,48,200,33,train) --near-sensors
RENDER_P5 = $(call render320,trainset320c,24,200,34,train) --near-sensors
RENDER_P7 = $(call render320,trainset320d,48,150,35,train2) --near-sensors
# Renders joined under one root by symlinks (b_cam_NN, c_cam_NN, ...): $(call mix,ROOT,b c).
mix = mkdir -p $(CACHE)/$(1) && for d in $(2); do for c in $(CACHE)/trainset320$$d/cam_*; do \
	ln -sfn $$c $(CACHE)/$(1)/$${d}_$$(basename $$c); done; done
# One background run at 240x320: $(call bg_train,RUN,DATA PREPARATION,TRAIN OPTIONS[,PRESET (lite)]).
define bg_train
	$(VENV)/bin/pip install -q -e .[train]
	mkdir -p $(CACHE)/runs/$(1)
	$(VAL_SET)
	nohup nice sh -c '$(2) && $(VENV)/bin/instr train --preset $(or $(4),lite) --input-size 240x320 --out $(CACHE)/runs/$(1) \
		$(3) --threads 2 --workers 0 --val-data $(CACHE)/val --val-every 500' >> $(CACHE)/runs/$(1)/train.log 2>&1 & \
		echo "rendering, then training in the background: tail -f $(CACHE)/runs/$(1)/train.log"
endef

train: setup
	$(call bg_train,deep_p1,$(RENDER_P4) && $(RENDER_P5) && $(call mix,trainmix5,b c),--init assets/instr_lite.pt \
		--data $(CACHE)/trainmix5 --steps $(DEEP_STEPS) --lr 1.5e-4 --seed 36,lite_deep)

# The fast preset (instr/model/presets.py: lite cut to 7 of its 16 EfficientNet blocks, 1 + 2 transformer
# layers, a 128x160 input, to run in about SGBM's time): the shipped lite weights' kept tensors, fine-tuned
# with every level training on phase 4's frames, in $(CACHE)/runs/fast. Run once (62 minutes) and not
# shipped: it segments at the classical baseline's level at 1.12x SGBM's time (model card).
FAST_STEPS ?= 3200
train-fast: setup
	$(VENV)/bin/pip install -q -e .[train]
	mkdir -p $(CACHE)/runs/fast
	$(VAL_SET)
	nohup nice sh -c '$(RENDER_P4) && $(VENV)/bin/instr train --preset fast --out $(CACHE)/runs/fast \
		--data $(CACHE)/trainset320b --steps $(FAST_STEPS) --lr 2e-4 --seed 40 --threads 2 --workers 0 \
		--val-data $(CACHE)/val --val-every 1000' >> $(CACHE)/runs/fast/train.log 2>&1 & \
		echo "rendering, then training in the background: tail -f $(CACHE)/runs/fast/train.log"

# Phase 7 (scored at step 1600, not shipped: domain 2 gained 2-4 mIoU, validation fell 1-3): the shipped
# weights on phase 4's frames plus 7200 from the broader generator (--split train2, seed 35).
train-phase7: setup
	$(call bg_train,lite_p7,$(RENDER_P4) && $(RENDER_P7) && $(call mix,trainmix7,b d),--init assets/instr_lite.pt \
		--data $(CACHE)/trainmix7 --steps $(PHASE7_STEPS) --lr 1.5e-4 --seed 35)

# Phase 6 (stopped at step 627, not scored): the shipped weights on trainmix5 with layer1/layer2 training
# (their BN statistics fixed), peak lr 2e-4.
train-phase6: setup
	$(call bg_train,lite_p6,$(RENDER_P4) && $(RENDER_P5) && $(call mix,trainmix5,b c),--init assets/instr_lite.pt \
		--data $(CACHE)/trainmix5 --steps $(PHASE6_STEPS) --lr 2e-4 --freeze "" --freeze-bn layer1$(comma)layer2 --seed 34)

# Phase 5 (tried, not shipped): the shipped weights on trainmix5, layer1/layer2 frozen, lr 1e-4.
train-phase5: setup
	$(call bg_train,lite_p5,$(RENDER_P4) && $(RENDER_P5) && $(call mix,trainmix5,b c),--init assets/instr_lite.pt \
		--data $(CACHE)/trainmix5 --steps $(PHASE5_STEPS) --lr 1e-4 --seed 34)

# Phase 4 (the shipped weights' run): the phase-3 weights fine-tuned on phase 4's render alone.
train-phase4: setup
	$(call bg_train,lite_p4,$(RENDER_P4),--init assets/instr_lite.pt --data $(CACHE)/trainset320b \
		--steps $(PHASE4_STEPS) --lr 1.5e-4 --seed 33)

train-phase3: setup
	$(call bg_train,lite320,$(RENDER_P3),--init $(INIT3) --data $(CACHE)/trainset320 --steps $(PHASE3_STEPS) \
		--lr 2e-4 --seed 32)

train-phase2: setup
	$(VENV)/bin/pip install -q -e .[train]
	mkdir -p $(CACHE)/runs/lite
	$(VAL_SET)
	test -f $(CACHE)/trainset/cam_47/surface_00/gt/199.png || $(VENV)/bin/instr render --out $(CACHE)/trainset \
		--random-cameras 48 --surfaces 1 --frames-per-surface 200 --width 256 --height 192 --seed 31 --split train
	nohup nice $(VENV)/bin/instr train --preset lite --out $(CACHE)/runs/lite --init assets/instr_lite.pt \
		--data $(CACHE)/trainset --steps $(PHASE2_STEPS) --seed 31 --threads 2 --workers 0 --val-data $(CACHE)/val \
		--val-every 500 >> $(CACHE)/runs/lite/train.log 2>&1 & echo "training in the background: tail -f $(CACHE)/runs/lite/train.log"

# Training-split frames for the tuning scripts (benchmarks/tune.py): 72 rendered frames, 36 per
# sensor, in $(CACHE)/tune and $(CACHE)/tune2, never validation, and 36 more in $(CACHE)/tune3 to check a
# choice on frames it was not made on. `make tune-set` renders them if missing.
TUNE_RENDER = $(VENV)/bin/instr render --surfaces 2 --frames-per-surface 9 --split train
tune-set: setup
	test -d $(CACHE)/tune/zed || ( $(TUNE_RENDER) --out $(CACHE)/tune --sensor rc_visard --seed 777 && \
		$(TUNE_RENDER) --out $(CACHE)/tune --sensor zed --seed 778 )
	test -d $(CACHE)/tune2/zed || ( $(TUNE_RENDER) --out $(CACHE)/tune2 --sensor rc_visard --seed 779 && \
		$(TUNE_RENDER) --out $(CACHE)/tune2 --sensor zed --seed 780 )
	test -d $(CACHE)/tune3/zed || ( $(TUNE_RENDER) --out $(CACHE)/tune3 --sensor rc_visard --seed 781 && \
		$(TUNE_RENDER) --out $(CACHE)/tune3 --sensor zed --seed 782 )

# The mask refiner the shipped weights carry (instr/read/mask_refiner.py, model card, "Training"):
# 1120 rendered training-split frames at 480x640 (560 per sensor, never validation: seeds 790-793 from
# the training generator, 794-795 from its broader train2 variant), the shipped network's reads of them
# cached in $(CACHE)/refiner, then 16000 steps on their query crops (resumable: its state is written
# to $(CACHE)/refiner/refiner_run.pt every 10 minutes, and the same command continues it), scored on
# the tune frames beside the unrefined read; writes the weights with it to
# $(CACHE)/refiner/lite_refined.pt (copy it over assets/instr_lite.pt to ship it). ~70 min here.
REFINE_RENDER = $(VENV)/bin/instr render --frames-per-surface 20 --workers 2
train-refiner: tune-set
	test -d $(CACHE)/refine_train/zed || ( $(REFINE_RENDER) --split train --out $(CACHE)/refine_train \
		--sensor rc_visard --surfaces 4 --seed 790 && $(REFINE_RENDER) --split train --out $(CACHE)/refine_train \
		--sensor zed --surfaces 4 --seed 791 )
	test -d $(CACHE)/refine_train2/zed || ( $(REFINE_RENDER) --split train --out $(CACHE)/refine_train2 \
		--sensor rc_visard --surfaces 12 --seed 792 && $(REFINE_RENDER) --split train --out $(CACHE)/refine_train2 \
		--sensor zed --surfaces 12 --seed 793 )
	test -d $(CACHE)/refine_train3/zed || ( $(REFINE_RENDER) --split train2 --out $(CACHE)/refine_train3 \
		--sensor rc_visard --surfaces 12 --seed 794 && $(REFINE_RENDER) --split train2 --out $(CACHE)/refine_train3 \
		--sensor zed --surfaces 12 --seed 795 )
	$(VENV)/bin/instr train-refiner --weights $(REFINE_FROM) \
		--data $(CACHE)/refine_train,$(CACHE)/refine_train2,$(CACHE)/refine_train3 --steps 16000 --seed 0 \
		--cache $(CACHE)/refiner --score $(CACHE)/tune,$(CACHE)/tune2 --log $(CACHE)/refiner/log.csv \
		--out $(CACHE)/refiner/lite_refined.pt
REFINE_FROM ?= assets/instr_lite.pt

# Score weights the way the model card does: `instr eval` at 480x640 on both validation sensors
# and the second held-out domain (rendered once into $(CACHE) if missing), each beside the classical
# baseline, plus the demo frames. Tables and JSON land in $(CACHE)/eval/$(TAG)_<set>_<sensor>.*
# INPUT_SIZE=192x256 scores another network input than the weights' default.
WEIGHTS ?= assets/instr_lite.pt
TAG ?= shipped
INPUT_SIZE ?=
# EXTRA_SIZES=192x256,288x384 scores the scale ensemble (instr eval --extra-sizes).
# MIRROR=on|off adds or drops the mirrored pass (instr eval --mirror / --no-mirror).
EXTRA_SIZES ?=
MIRROR ?=
EVAL_ARGS = --weights $(WEIGHTS) $(if $(INPUT_SIZE),--input-size $(INPUT_SIZE)) \
	$(if $(EXTRA_SIZES),--extra-sizes $(EXTRA_SIZES)) $(if $(filter on,$(MIRROR)),--mirror) \
	$(if $(filter off,$(MIRROR)),--no-mirror)
eval: setup
	mkdir -p $(CACHE)/eval
	$(VAL_SET)
	test -d $(CACHE)/domain2/zed || ( $(VENV)/bin/instr render --out $(CACHE)/domain2 --sensor rc_visard \
		--surfaces 2 --frames-per-surface 12 --seed 950 --split domain2 && $(VENV)/bin/instr render --out \
		$(CACHE)/domain2 --sensor zed --surfaces 2 --frames-per-surface 12 --seed 951 --split domain2 )
	for set in val domain2; do for s in rc_visard zed; do $(VENV)/bin/instr eval --data $(CACHE)/$$set --sensor $$s \
		$(EVAL_ARGS) --json $(CACHE)/eval/$(TAG)_$${set}_$$s.json > $(CACHE)/eval/$(TAG)_$${set}_$$s.txt \
		|| exit 2; done; done
	for s in rc_visard zed; do $(VENV)/bin/instr eval --data assets/demo --sensor $$s $(EVAL_ARGS) \
		--json $(CACHE)/eval/$(TAG)_demo_$$s.json > $(CACHE)/eval/$(TAG)_demo_$$s.txt || exit 2; done
	tail -n 9 $(CACHE)/eval/$(TAG)_*.txt
