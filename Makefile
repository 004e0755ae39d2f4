# Two entry points: `make demo` and `make test`. Each builds .venv on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_DIR ?= data/demo
DEMO_OBJECTS ?= 20

.PHONY: demo test lint format clean runtime gpu-check

$(STAMP): setup.cfg pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,ray]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/supbench synth --out $(DEMO_DIR) --scale mini --seed 0 --quiet
	$(BIN)/supbench curate nuscenes --dataroot $(DEMO_DIR)/nuscenes --split val \
		--out $(DEMO_DIR)/curated/nuscenes-val --quiet
	$(BIN)/supbench inspect $(DEMO_DIR)/curated/nuscenes-val --png $(DEMO_DIR)/curated/nuscenes-val.png
	# Runs start afresh: a folder of an earlier checkpoint would be refused (run_settings.json).
	rm -rf $(DEMO_DIR)/runs
	$(BIN)/supbench run --method supnerf --data $(DEMO_DIR)/curated/nuscenes-val --limit $(DEMO_OBJECTS) \
		--out $(DEMO_DIR)/runs/supnerf --quiet
	$(BIN)/supbench run --method autorf --data $(DEMO_DIR)/curated/nuscenes-val --limit $(DEMO_OBJECTS) \
		--out $(DEMO_DIR)/runs/autorf --quiet
	$(BIN)/supbench run --method autorf-fcos --data $(DEMO_DIR)/curated/nuscenes-val --limit $(DEMO_OBJECTS) \
		--detections $(DEMO_DIR)/nuscenes/detections/fcos3d_simulated.json --out $(DEMO_DIR)/runs/autorf-fcos --quiet
	$(BIN)/supbench report --results $(DEMO_DIR)/runs/supnerf $(DEMO_DIR)/runs/autorf $(DEMO_DIR)/runs/autorf-fcos --out reports/demo

test: $(STAMP)
	$(BIN)/ruff check supnerf_bench tests
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check supnerf_bench tests
	$(BIN)/ruff format --check supnerf_bench tests

format: $(STAMP)
	$(BIN)/ruff format supnerf_bench tests

# Run-time table (benchmarks/runtime.py; the report's run-time table) and the one-command GPU check.
runtime: $(STAMP)
	$(BIN)/python benchmarks/runtime.py --out reports/runtime

gpu-check: $(STAMP)
	bash benchmarks/gpu_check.sh $(or $(OUT),reports/gpu-check)

clean:
	rm -rf $(VENV) $(DEMO_DIR)
