# PSC — the two commands of the README, and their parts.
#
#   make demo   fresh machine → venv + build → the quickstart run (CPU JAX) trained and evaluated
#   make test   fresh machine → venv + build → cargo tests + pytest (pipeline) + pytest (integration)
#
# Needs only python3 (3.11+, with its shared libpython, as pyenv/Debian provide) and cargo.
# JAX's persistent compilation cache lives in .cache/jax (ignored by git), so repeated runs and
# tests skip most XLA compilation.

PYTHON ?= python3
VENV ?= .venv
VENV_PY := $(CURDIR)/$(VENV)/bin/python
export CARGO_TARGET_DIR ?= $(CURDIR)/target
PSC := $(CARGO_TARGET_DIR)/release/psc
# The interpreter pyo3 builds against (its libpython gets an rpath in the binary).
export PYO3_PYTHON := $(VENV_PY)
export JAX_COMPILATION_CACHE_DIR ?= $(CURDIR)/.cache/jax
DEMO_RUN ?= runs/quickstart/psc/seed_13

.PHONY: venv build demo test test-rust test-python test-integration clean

venv: $(VENV)/.installed

# Re-install when the pinned dependencies change.
$(VENV)/.installed: jax_pipeline/pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(VENV_PY) -m pip install --quiet --upgrade pip
	$(VENV_PY) -m pip install --quiet -e './jax_pipeline[test]'
	touch $@

build: venv
	cargo build --release --locked

demo: build
	$(PSC) train --config configs/quickstart.toml --out $(DEMO_RUN) --overwrite
	$(PSC) eval $(DEMO_RUN)
	$(PSC) info $(DEMO_RUN)

test: build test-rust test-python test-integration

# All features: the fake-backend loop tests and the embedded-Python tests (which must not skip).
test-rust: build
	PSC_REQUIRE_PYTHON_TESTS=1 PSC_TEST_VENV=$(CURDIR)/$(VENV) cargo test --release --locked --all-features

test-python: venv
	cd jax_pipeline && JAX_PLATFORMS=cpu $(VENV_PY) -m pytest -q tests

# The real binary driving real CPU JAX. `-P`: don't put the cwd on sys.path (the repo's
# jax_pipeline/ project dir would shadow the installed package).
test-integration: build
	PSC_BIN=$(PSC) JAX_PLATFORMS=cpu $(VENV_PY) -P -m pytest -q tests

clean:
	rm -rf $(CARGO_TARGET_DIR) $(VENV) .cache runs
