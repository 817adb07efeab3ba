# femtools: the two set-up-and-go commands are `make demo` and `make test`.
# Both create .venv (and install the Debian packages the wheels need) on first use.
VENV ?= .venv
BIN  := $(VENV)/bin
OUT  ?= out

.PHONY: setup demo test test-all bench clean

setup: $(VENV)/.femtools-installed

$(VENV)/.femtools-installed: pyproject.toml scripts/setup.sh
	VENV=$(VENV) ./scripts/setup.sh

# The main job on the synthetic default: every model-construction stage, one report.
demo: setup
	$(BIN)/femtools build $(OUT)
	@echo "demo: model in $(OUT)/, report $(OUT)/report/index.html"

# The test suite (what CI runs): the linter, then the tests.
test: setup
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -m "not slow"

test-all: setup
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

bench: setup
	$(BIN)/python -m pip install -q -e '.[bench]'
	$(BIN)/python benchmarks/bench_build_model.py --dataset $(OUT)/synthetic/FaceWarehouse
	$(BIN)/python benchmarks/bench_register.py --bundle $(OUT)/model --donor $(OUT)/synthetic/BFM/01_MorphableModel.mat
	$(BIN)/python benchmarks/bench_project.py --bundle $(OUT)/model
	$(BIN)/python benchmarks/bench_render.py $(OUT)
	$(BIN)/python benchmarks/bench_synth_frames.py $(OUT)
	$(BIN)/python benchmarks/bench_uv_holes.py
	$(BIN)/python benchmarks/bench_register_truth.py

clean:
	rm -rf $(OUT) .pytest_cache
