# Two entry points (see README): `make app` and `make test`.
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: app test setup lint bench train train-phase2 train-phase3 train-phase4 train-phase5 eval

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

# Model training in the background (model card, "Training"). Phase 6, the current run: fine-tune the
# shipped (phase-4) weights at 240x320 (the inference size) with the backbone's first two levels no longer
# frozen (--freeze '', their lr 0.3x; their BatchNorm statistics stay fixed, --freeze-bn) and a higher
# peak lr (2e-4), on phase 5's 14400 frames (phase 4's render plus a fresh one: 24 new random cameras,
# half near rc_visard / ZED, seed 34, joined by symlinks in $(CACHE)/trainmix5), in
# $(CACHE)/runs/lite_p6, 2200 steps (~100 min on 2 cores). Why: phase 5's loss stayed flat with
# layer1/layer2 frozen at lr 1e-4, so the lever is capacity where the matching features start, not more
# frames. A run resumes from its own checkpoint; renders resume too (--resume), so an interrupted
# `make train` just runs again. Pre-rendered frames with fresh augmentation train 2x faster than
# rendering on the fly here (benchmarks/bench_training.py). `make train-phase5` / `-phase4` / `-phase3` /
# `-phase2` are the runs before it.
CACHE ?= $(HOME)/.cache/instr
PHASE2_STEPS ?= 12000
PHASE3_STEPS ?= 8000
PHASE4_STEPS ?= 2600
PHASE5_STEPS ?= 3200
PHASE6_STEPS ?= 2200
INIT3 = $(if $(wildcard $(CACHE)/runs/lite/last.pt),$(CACHE)/runs/lite/last.pt,assets/instr_lite.pt)
VAL_SET = test -d $(CACHE)/val/zed || ( $(VENV)/bin/instr render --out $(CACHE)/val --sensor rc_visard --surfaces 2 \
	--frames-per-surface 12 --seed 900 --split val && $(VENV)/bin/instr render --out $(CACHE)/val --sensor zed \
	--surfaces 2 --frames-per-surface 12 --seed 901 --split val )
RENDER_P4 = $(VENV)/bin/instr render --out $(CACHE)/trainset320b --random-cameras 48 --near-sensors --surfaces 1 \
	--frames-per-surface 200 --width 320 --height 240 --seed 33 --split train --workers 2 --resume
RENDER_P5 = $(VENV)/bin/instr render --out $(CACHE)/trainset320c --random-cameras 24 --near-sensors --surfaces 1 \
	--frames-per-surface 200 --width 320 --height 240 --seed 34 --split train --workers 2 --resume
# Phase 5's set: every cam folder of both renders under one root (b_cam_NN, c_cam_NN).
MIX5 = mkdir -p $(CACHE)/trainmix5 && for d in b c; do for c in $(CACHE)/trainset320$$d/cam_*; do \
	ln -sfn $$c $(CACHE)/trainmix5/$${d}_$$(basename $$c); done; done
train: setup
	$(VENV)/bin/pip install -q -e .[train]
	mkdir -p $(CACHE)/runs/lite_p6
	$(VAL_SET)
	nohup nice sh -c '$(RENDER_P4) && $(RENDER_P5) && $(MIX5) && \
		$(VENV)/bin/instr train --preset lite --input-size 240x320 --out $(CACHE)/runs/lite_p6 --init assets/instr_lite.pt \
		--data $(CACHE)/trainmix5 --steps $(PHASE6_STEPS) --lr 2e-4 --freeze "" --freeze-bn layer1,layer2 --seed 34 --threads 2 --workers 0 \
		--val-data $(CACHE)/val --val-every 500' >> $(CACHE)/runs/lite_p6/train.log 2>&1 & \
		echo "rendering, then training in the background: tail -f $(CACHE)/runs/lite_p6/train.log"

# Phase 5 (tried, not shipped): the shipped weights on trainmix5, layer1/layer2 frozen, lr 1e-4.
train-phase5: setup
	$(VENV)/bin/pip install -q -e .[train]
	mkdir -p $(CACHE)/runs/lite_p5
	$(VAL_SET)
	nohup nice sh -c '$(RENDER_P4) && $(RENDER_P5) && $(MIX5) && \
		$(VENV)/bin/instr train --preset lite --input-size 240x320 --out $(CACHE)/runs/lite_p5 --init assets/instr_lite.pt \
		--data $(CACHE)/trainmix5 --steps $(PHASE5_STEPS) --lr 1e-4 --seed 34 --threads 2 --workers 0 \
		--val-data $(CACHE)/val --val-every 500' >> $(CACHE)/runs/lite_p5/train.log 2>&1 & \
		echo "rendering, then training in the background: tail -f $(CACHE)/runs/lite_p5/train.log"

# Phase 4 (the shipped weights' run): the phase-3 weights fine-tuned on phase 4's render alone.
train-phase4: setup
	$(VENV)/bin/pip install -q -e .[train]
	mkdir -p $(CACHE)/runs/lite_p4
	$(VAL_SET)
	nohup nice sh -c '$(RENDER_P4) && \
		$(VENV)/bin/instr train --preset lite --input-size 240x320 --out $(CACHE)/runs/lite_p4 --init assets/instr_lite.pt \
		--data $(CACHE)/trainset320b --steps $(PHASE4_STEPS) --lr 1.5e-4 --seed 33 --threads 2 --workers 0 \
		--val-data $(CACHE)/val --val-every 500' >> $(CACHE)/runs/lite_p4/train.log 2>&1 & \
		echo "rendering, then training in the background: tail -f $(CACHE)/runs/lite_p4/train.log"

train-phase3: setup
	$(VENV)/bin/pip install -q -e .[train]
	mkdir -p $(CACHE)/runs/lite320
	$(VAL_SET)
	nohup nice sh -c '$(VENV)/bin/instr render --out $(CACHE)/trainset320 --random-cameras 48 --surfaces 1 \
		--frames-per-surface 200 --width 320 --height 240 --seed 32 --split train --workers 1 --resume && \
		$(VENV)/bin/instr train --preset lite --input-size 240x320 --out $(CACHE)/runs/lite320 --init $(INIT3) \
		--data $(CACHE)/trainset320 --steps $(PHASE3_STEPS) --lr 2e-4 --seed 32 --threads 2 --workers 0 \
		--val-data $(CACHE)/val --val-every 500' >> $(CACHE)/runs/lite320/train.log 2>&1 & \
		echo "rendering, then training in the background: tail -f $(CACHE)/runs/lite320/train.log"

train-phase2: setup
	$(VENV)/bin/pip install -q -e .[train]
	mkdir -p $(CACHE)/runs/lite
	$(VAL_SET)
	test -f $(CACHE)/trainset/cam_47/surface_00/gt/199.png || $(VENV)/bin/instr render --out $(CACHE)/trainset \
		--random-cameras 48 --surfaces 1 --frames-per-surface 200 --width 256 --height 192 --seed 31 --split train
	nohup nice $(VENV)/bin/instr train --preset lite --out $(CACHE)/runs/lite --init assets/instr_lite.pt \
		--data $(CACHE)/trainset --steps $(PHASE2_STEPS) --seed 31 --threads 2 --workers 0 --val-data $(CACHE)/val \
		--val-every 500 >> $(CACHE)/runs/lite/train.log 2>&1 & echo "training in the background: tail -f $(CACHE)/runs/lite/train.log"

# Score weights the way the model card does: `instr eval` at 480x640 on both validation sensors
# and the second held-out domain (rendered once into $(CACHE) if missing), each beside the classical
# baseline, plus the demo frames. Tables and JSON land in $(CACHE)/eval/$(TAG)_<set>_<sensor>.*
# INPUT_SIZE=192x256 scores another network input than the weights' default.
WEIGHTS ?= assets/instr_lite.pt
TAG ?= shipped
INPUT_SIZE ?=
EVAL_ARGS = --weights $(WEIGHTS) $(if $(INPUT_SIZE),--input-size $(INPUT_SIZE))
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
	tail -n 7 $(CACHE)/eval/$(TAG)_*.txt
