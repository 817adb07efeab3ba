# femtools: the two set-up-and-go commands are `make demo` and `make test`.
# Both create .venv (and install the Debian packages the wheels need) on first use.
VENV ?= .venv
BIN  := $(VENV)/bin
OUT  ?= out

.PHONY: setup demo test test-all bench clean

setup: $(VENV)/.femtools-installed

$(VENV)/.femtools-installed: pyproject.toml scripts/setup.sh
	VENV=$(VENV) ./scripts/setup.sh

# The main job on the synthetic default: synthetic data -> bilinear model bundle + QA reports.
demo: setup
	$(BIN)/femtools synth $(OUT)/synthetic
	$(BIN)/femtools build-model $(OUT)/synthetic/FaceWarehouse $(OUT)/model
	$(BIN)/femtools qa $(OUT)/synthetic/FaceWarehouse $(OUT)/qa/facewarehouse
	$(BIN)/femtools qa $(OUT)/synthetic/BFM/01_MorphableModel.mat $(OUT)/qa/donor
	@echo "demo: model bundle in $(OUT)/model, reports in $(OUT)/model/qa/index.html and $(OUT)/qa/"

# The test suite (what CI runs).
test: setup
	$(BIN)/python -m pytest -q -m "not slow"

test-all: setup
	$(BIN)/python -m pytest -q

bench: setup
	$(BIN)/python benchmarks/bench_build_model.py

clean:
	rm -rf $(OUT) .pytest_cache
