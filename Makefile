# Every target creates .venv if missing and installs what it needs, so a fresh clone with Python 3.11+ works.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
OUT    ?= out/demo
# the demo includes the real frames when the shared data folder sits beside the repository
DATA   ?= $(wildcard ../shared/data)

.PHONY: demo test bench figures install clean

# the accuracy experiments behind the README's figures (each writes results/<name>.json)
FIGURES := pcam_accuracy colour_spaces planes_accuracy localize_carmen calibrate_real calibrate_synth

$(PY):
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[test]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(PY) -m floorjax.cli demo --out $(OUT) $(if $(DATA),--data $(DATA))

# Two pytest runs, and tests/conftest.py frees compiled programs after every module: each XLA:CPU executable
# holds ~6 memory maps, and the whole suite in one process reached the kernel's limit (vm.max_map_count), where XLA
# crashed inside a compile (segfault / abort late in the run).
# Each run spreads its test files over TEST_WORKERS processes (pytest-xdist): most of the suite is XLA compiling on
# one thread, so one worker per core nearly halves the wall time on 2 cores. Whole files go to one worker
# (--dist loadfile) so module fixtures, such as the experiments' smoke runs, run once. TEST_WORKERS=0: no workers.
TEST_WORKERS ?= 2
XDIST := $(if $(filter 0,$(TEST_WORKERS)),,-n $(TEST_WORKERS) --dist loadfile)
test: $(STAMP)
	$(PY) -m pytest -q $(XDIST) --ignore-glob='tests/test_sweep*.py'
	$(PY) -m pytest -q $(XDIST) tests/test_sweep*.py

bench: $(STAMP)
	$(PY) -m pip install --quiet -e ".[test,bench]" || echo "open3d unavailable: Open3D peers will be skipped"
	@for b in experiments/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

# every experiment runs even when one reports a failed check of its own (planes_accuracy exits 1 while a frame has
# no floor found: TUM desk 1's cloud pipeline); the target fails at the end, naming them
figures: $(STAMP)
	@failed=""; for e in $(FIGURES); do echo "== experiments/$$e.py"; $(PY) experiments/$$e.py || failed="$$failed $$e"; \
	done; if [ -n "$$failed" ]; then echo "experiments with failed checks:$$failed"; exit 1; fi

clean:
	rm -rf $(VENV) out results *.egg-info
