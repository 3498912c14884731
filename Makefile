# Two commands on a fresh machine: `make demo` and `make test`.
# The virtualenv is rebuilt only when pyproject.toml changes (the stamp file).
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
# torch first and pinned: here 2.13.0 is a CPU build on local disk; installing it before the
# package keeps pip from resolving a multi-GB CUDA build for the `torch` requirement.
TORCH   ?= torch==2.13.0

.PHONY: setup demo test bench clean-venv

setup: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet "$(TORCH)"
	$(BIN)/python -m pip install --quiet -e ".[test,hf,lerobot,dask,tune]"
	@# Real-browser tests use Debian's chromium (never a browser download).
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 \
	  && apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } \
	  || echo "note: Debian chromium not installed (needs root); browser tests will be skipped"
	touch $(STAMP)

demo: setup
	$(BIN)/kinedepth-viz serve --data demo_data/panda_random

test: setup
	$(BIN)/ruff check kinedepth_viz tests benchmarks
	$(BIN)/ruff format --check kinedepth_viz tests benchmarks
	$(BIN)/python -m pytest -q

bench: setup
	for b in benchmarks/*.py; do $(BIN)/python $$b; done

clean-venv:
	rm -rf $(VENV)

# docs/results.md, its figures and JSON: Table I (25 trajectories), the curve-fit table and Table II
# (100 pick-and-place trials x 8 methods at 640x480: hours on 2 cores, see docs/pickplace.md for the
# measured time per trial and where it goes). Plus Table I and the curve-fit
# table with the harsh depth model (8 trajectories x 60 frames: a few minutes) and the sensitivity
# study (8 depth models x 8 trajectories x 60 frames: about 10 min, extrapolated from 2 x 30).
.PHONY: results
results: setup
	$(BIN)/kinedepth-viz results --workers 2 --force
