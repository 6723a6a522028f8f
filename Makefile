# The two commands of the README: `make demo` and `make test`. Each creates or reuses .venv
# from the pinned requirements by itself.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.bodyfit-installed
PIP := $(BIN)/python -m pip --disable-pip-version-check -q

.PHONY: demo demo-bag refine-demo test lint bench venv clean

venv: $(STAMP)

$(STAMP): requirements.txt constraints.txt setup.py setup.cfg package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(PIP) install pip==26.3
	$(PIP) install -r requirements.txt -c constraints.txt
	$(PIP) install --no-deps --no-build-isolation -e .
	touch $@

# The main job: track the bundled demo bag offline, refine shape and motion in one batch
# fit, write the model, motion and report into out/demo, and score the track alone and the
# refinement against the bag's truth.
demo: $(STAMP)
	OPENBLAS_NUM_THREADS=1 $(BIN)/refine_shape bags/demo --init-clicks bags/demo/clicks.yaml \
		--output out/demo --overwrite --truth bags/demo

# The same (the demo runs refine_shape since the batch fit takes seconds, not minutes).
refine-demo: demo

# Regenerate the bundled demo bag (deterministic: the same bytes every time).
demo-bag: $(STAMP)
	$(BIN)/make_demo_bag --output bags/demo --seed 0 --overwrite

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 --dist loadfile

lint: $(STAMP)
	$(BIN)/ruff check bodyfit_ros test bench launch setup.py

bench: $(STAMP)
	OPENBLAS_NUM_THREADS=1 $(BIN)/python bench/run_all.py

clean:
	rm -rf $(VENV) build install log .pytest_cache
