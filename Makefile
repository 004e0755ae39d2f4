# Two entry points: `make demo` and `make test`. Each builds .venv on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEV_STAMP := $(VENV)/.installed-dev
PY_SOURCES := supnerf_bench tests benchmarks examples
DEMO_DIR ?= data/demo
DEMO_OBJECTS ?= 20

.PHONY: demo demo-ablations test lint format clean runtime gpu-check

# The demo needs the package only; the tests also need the dev, ray and mesh extras (installed on top).
# uv installs the same pinned releases as pip in a third of the time (parallel downloads and
# unpacking: 79 s against 214 s for the package on this 2-core machine, docs/speed-and-scale.md).
# It goes into the venv with the system's pip (`pip --python`), so the venv is made without its
# own pip; where uv cannot be had or fails, the venv gets pip and pip does the install.
INSTALL = ($(PYTHON) -m pip --python $(BIN)/python install --quiet 'uv>=0.5,<1' \
	&& $(BIN)/uv pip install --quiet --python $(BIN)/python $(1)) \
	|| (echo "uv unavailable or failed: installing with pip" && $(BIN)/python -m ensurepip --upgrade >/dev/null \
	&& $(BIN)/python -m pip install --quiet $(1))
# uv, unlike pip, compiles no bytecode at install time, and where PYTHONDONTWRITEBYTECODE is set
# (it is on these machines) every supbench process would compile torch's modules again: about
# 4 s each. Python's default lets the first process write the bytecode of what it imports.
unexport PYTHONDONTWRITEBYTECODE

$(STAMP): setup.cfg pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv --without-pip $(VENV)
	@echo "== installing supnerf-bench and its pinned dependencies into $(VENV) (pinned in setup.cfg: $$(grep -o "torch==[0-9.]*" setup.cfg))"
	$(call INSTALL,-e .)
	touch $(STAMP)

# In a variable, so that $(call) does not split the extras at their comma. The example method plugin
# (examples/box-prior, docs/adding-a-method.md) goes in with them, so that tests/test_plugin_method.py runs.
EXAMPLE_PLUGIN := examples/box-prior
DEV_SPEC := -e '.[dev,ray,mesh]' -e $(EXAMPLE_PLUGIN)
$(DEV_STAMP): $(STAMP) $(EXAMPLE_PLUGIN)/pyproject.toml
	$(call INSTALL,$(DEV_SPEC))
	touch $(DEV_STAMP)

# The demo: the nuScenes val scenes of the synthetic world only (the split it curates; the same
# scenes, byte for byte, as in the whole world), then the three methods
# on the fast path, which is exact up to floating-point order for the demo checkpoints (they were trained
# with the box support; docs/speed-and-scale.md). `supbench run` itself keeps the paper's protocol as
# its default (--sampling sphere --precision float32).
DEMO_REPORT ?= reports/demo
# --precision auto: float32 on a CPU without native bfloat16 (this project's), so that a fresh `make demo` equals
# the committed report to float order there; auto takes bfloat16 where the CPU multiplies it natively (AMX,
# AVX512-BF16), which moves the second decimal: `make demo DEMO_PRECISION=float32` gives the committed numbers.
DEMO_PRECISION ?= auto
DEMO_FAST := --sampling box --precision $(DEMO_PRECISION) --batch-size 16
DEMO_DATA := $(DEMO_DIR)/curated/nuscenes-val
# Where the demo's instance masks come from: the demo detector (default), or the world's simulated
# masks (perturbed true masks, `make demo DEMO_MASK_SOURCE=simulated`) for comparison.
DEMO_MASK_SOURCE ?= detector
ifeq ($(DEMO_MASK_SOURCE),detector)
DEMO_MASKS := $(DEMO_DIR)/masks/nuscenes-val-demo-detector.parquet
else ifeq ($(DEMO_MASK_SOURCE),simulated)
DEMO_MASKS := $(DEMO_DIR)/nuscenes/masks.jsonl
else
$(error DEMO_MASK_SOURCE must be detector or simulated, not $(DEMO_MASK_SOURCE))
endif

demo: $(STAMP)
	@echo "== [1/6] synthetic world, nuScenes val scenes (mini scale, seed 0) -> $(DEMO_DIR)/nuscenes"
	$(BIN)/supbench synth --out $(DEMO_DIR) --scale mini --seed 0 --datasets nuscenes --nuscenes-split val
ifeq ($(DEMO_MASK_SOURCE),detector)
	@echo "== [2/6] instance masks of its val split: the demo detector (models/maskrcnn-demo.pt) -> $(DEMO_MASKS)"
	$(BIN)/supbench masks nuscenes --dataroot $(DEMO_DIR)/nuscenes --split val --classes all --out $(DEMO_MASKS) \
		--overwrite
else
	@echo "== [2/6] DEMO_MASK_SOURCE=simulated: the world's simulated masks ($(DEMO_MASKS))"
endif
	@echo "== [3/6] curate the val split from those masks -> $(DEMO_DATA)"
	$(BIN)/supbench curate nuscenes --dataroot $(DEMO_DIR)/nuscenes --split val --masks $(DEMO_MASKS) \
		--out $(DEMO_DATA) --overwrite
	$(BIN)/supbench inspect $(DEMO_DATA) --png $(DEMO_DIR)/curated/nuscenes-val.png
	@# Runs start afresh: a folder of an earlier checkpoint would be refused (run_settings.json).
	rm -rf $(DEMO_DIR)/runs
	@echo "== [4/6] SUP-NeRF on $(DEMO_OBJECTS) objects: FF + 50 iterations ($(DEMO_FAST))"
	$(BIN)/supbench run --method supnerf --data $(DEMO_DATA) --limit $(DEMO_OBJECTS) $(DEMO_FAST) \
		--out $(DEMO_DIR)/runs/supnerf
	@echo "== [5/6] AutoRF, from a random pose and from the simulated FCOS3D detections"
	$(BIN)/supbench run --method autorf --data $(DEMO_DATA) --limit $(DEMO_OBJECTS) $(DEMO_FAST) \
		--out $(DEMO_DIR)/runs/autorf
	$(BIN)/supbench run --method autorf-fcos --data $(DEMO_DATA) --limit $(DEMO_OBJECTS) $(DEMO_FAST) \
		--detections $(DEMO_DIR)/nuscenes/detections/fcos3d_simulated.json --out $(DEMO_DIR)/runs/autorf-fcos
	@echo "== [6/6] report -> $(DEMO_REPORT)"
	$(BIN)/supbench report --results $(DEMO_DIR)/runs/supnerf $(DEMO_DIR)/runs/autorf $(DEMO_DIR)/runs/autorf-fcos \
		--out $(DEMO_REPORT)
	@echo "== done: open $(DEMO_REPORT)/index.html (or read $(DEMO_REPORT)/README.md)"

# The paper's framework ablation (tab:ablation:model:training) beside the demo's three systems, on the demo's
# objects (run `make demo` first): CodeNeRF (the decoder alone) from a random pose, CodeNeRF and AutoRF started
# from the demo pose network (models/pnet-demo.pt, PNet = E + P trained alone), then one report of all six runs.
DEMO_ABLATIONS_REPORT ?= reports/demo-ablations
demo-ablations: $(STAMP)
	@test -d $(DEMO_DATA) || { echo "run make demo first ($(DEMO_DATA) is missing)"; exit 2; }
	rm -rf $(DEMO_DIR)/runs-ablations
	@echo "== [1/2] CodeNeRF, CodeNeRF+PNet and AutoRF+PNet on $(DEMO_OBJECTS) objects ($(DEMO_FAST))"
	for m in codenerf codenerf-pnet autorf-pnet; do \
		$(BIN)/supbench run --method $$m --data $(DEMO_DATA) --limit $(DEMO_OBJECTS) $(DEMO_FAST) \
			--out $(DEMO_DIR)/runs-ablations/$$m || exit 1; \
	done
	@echo "== [2/2] report -> $(DEMO_ABLATIONS_REPORT)"
	$(BIN)/supbench report --results $(DEMO_DIR)/runs/supnerf $(DEMO_DIR)/runs/autorf $(DEMO_DIR)/runs/autorf-fcos \
		$(DEMO_DIR)/runs-ablations/codenerf $(DEMO_DIR)/runs-ablations/codenerf-pnet \
		$(DEMO_DIR)/runs-ablations/autorf-pnet --out $(DEMO_ABLATIONS_REPORT)

# Lint (ruff.toml: line length 120 enforced) and the formatter's check run before the suite.
test: $(DEV_STAMP)
	$(BIN)/ruff check $(PY_SOURCES)
	$(BIN)/ruff format --check $(PY_SOURCES)
	$(BIN)/python -m pytest

lint: $(DEV_STAMP)
	$(BIN)/ruff check $(PY_SOURCES)
	$(BIN)/ruff format --check $(PY_SOURCES)

format: $(DEV_STAMP)
	$(BIN)/ruff format $(PY_SOURCES)

# Run-time table (benchmarks/runtime.py; the report's run-time table) and the one-command GPU check
# (benchmarks/gpu_check.sh: the release protocol's parity and speed on CUDA, the toolkit's run time
# beside it; exits 3 without a GPU; `make gpu-check DRY_RUN=1`: the CPU dry run at toy sizes).
runtime: $(STAMP)
	$(BIN)/python benchmarks/runtime.py --out reports/runtime

gpu-check: $(STAMP)
	bash benchmarks/gpu_check.sh $(or $(OUT),reports/gpu-check)

clean:
	rm -rf $(VENV) $(DEMO_DIR)
