# Set-up and the two main jobs. `make demo` and `make test` both create .venv when missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast venv system-packages clean

# Debian packages behind optional features: Open3D's wheel links libusb-1.0 (`aarmvs mesh`, the Open3D
# path of the Tanks evaluation); the browser tests drive chromium-headless-shell. Installed when apt-get
# can (as root); otherwise a note says what is missing: `aarmvs mesh` then names the package, the Tanks
# evaluation uses its NumPy path, and the browser tests skip.
SYSTEM_PACKAGES := libusb-1.0-0 chromium-headless-shell

system-packages:
	@missing=""; for p in $(SYSTEM_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -z "$$missing" ]; then exit 0; fi; \
	if command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ]; then \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; \
	else echo "note: not installed:$$missing (apt-get install -y$$missing as root enables mesh and browser tests)"; fi

$(STAMP): pyproject.toml
	-@$(MAKE) --no-print-directory system-packages
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# The CPU wheel first, so that no range below ever pulls a multi-GB CUDA build.
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[dev,train,colmap,view,mesh]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/aarmvs demo

# One test process per core (pytest-xdist); the tests of one xdist_group share a process (tests/conftest.py).
PYTEST_WORKERS ?= auto
PARALLEL := -n $(PYTEST_WORKERS) --dist loadgroup

test: $(STAMP)
	$(BIN)/python -m pytest -q $(PARALLEL)

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow" $(PARALLEL)

clean:
	rm -rf $(VENV) build src/*.egg-info .pytest_cache
