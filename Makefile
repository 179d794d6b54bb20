# PSC — the two commands of the README, and their parts.
#
#   make demo   fresh machine → venv + build → the demo cohort (4 curricula × 2 seeds, CPU JAX, on the
#               demo task where envs graduate early: configs/demo.toml): trained, evaluated and
#               reported under runs/demo/, the shipped teacher evaluated, the allocation per method
#   make test   fresh machine → venv + build → cargo tests + pytest (pipeline) + pytest (integration)
#               + `psc sweep --slurm` on a real single-node Slurm (installs the Debian Slurm
#               packages if missing; needs root or sudo); prints its own duration at the end
#   make test-fast  the edit-test loop (no root, no apt; docs/testing.md): Rust tests (dev profile), the pipeline
#               tests not marked slow, the fake-backend integration tests
#
# Needs only python3 (3.11+, with its shared libpython, as pyenv/Debian provide) and cargo; `make test`
# also installs OSMesa and strace from Debian packages where they are missing (render-deps, test-deps).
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
# The suites compile at XLA's backend optimization level 0: on CPU the MJX env's programs then compile
# in about half the time and run about 3× slower, which pays where a test runs a program for a few
# iterations or steps; the long rollouts (evaluation, the standing tests) keep level 3
# (jax_pipeline/xla.py, docs/testing.md). `make test TEST_XLA_FLAGS=`: XLA's defaults throughout.
TEST_XLA_FLAGS ?= --xla_backend_optimization_level=0
TEST_XLA_ENV = XLA_FLAGS="$(TEST_XLA_FLAGS) $$XLA_FLAGS"
TEST_JAX_ENV = JAX_PLATFORMS=cpu $(TEST_XLA_ENV)

.PHONY: venv build cargo-build setup system-deps lint render-deps test-deps demo demo-all demo-setup test test-all test-fast test-rust test-python \
	test-rust-fast test-rust-integration-fast dev-build test-python-fast test-integration test-integration-fast test-slurm test-integration-slurm slurm-packages clean gpu-bundle

venv: $(VENV)/.installed

# The bare interpreter: what pip installs into and what cargo's pyo3 build reads (so the release
# build need not wait for pip).
$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)

# Re-install when the pinned dependencies change.
$(VENV)/.installed: jax_pipeline/pyproject.toml | $(VENV)/bin/python
	$(PYTHON) -m venv $(VENV)
	$(VENV_PY) -m pip install --quiet --upgrade pip
	$(VENV_PY) -m pip install --quiet -e './jax_pipeline[test]'
	@# An existing venv upgraded from mujoco 3.x (one package) to 4.x (mujoco + mujoco-core): the
	@# old package's removal takes the new bindings' files with it; reinstall them.
	@$(VENV_PY) -c 'import mujoco' 2>/dev/null || $(VENV_PY) -m pip install --quiet --force-reinstall \
		--no-deps "mujoco==4.2.0" "mujoco-core==4.2.0"
	touch $@

build: venv cargo-build

# Without make's jobserver: under `make setup`'s -j3 every token is held by the three jobs, and
# cargo (a jobserver client) would compile one crate at a time until pip is done.
cargo-build: | $(VENV)/bin/python
	MAKEFLAGS= MFLAGS= cargo build --release --locked

# make test's set-up, three jobs at once (on a fresh machine each waits on the network or the CPU
# at other times): pip into the venv, the release build, the Debian packages (one after another:
# apt takes a lock).
setup: $(VENV)/bin/python
	@$(MAKE) --no-print-directory -j3 --output-sync=target venv cargo-build system-deps

system-deps:
	@$(MAKE) --no-print-directory render-deps && $(MAKE) --no-print-directory test-deps && \
		$(MAKE) --no-print-directory slurm-packages

# The demo cohort (sweeps/demo.toml), then the shipped fixed-task teacher on a CPU-sized grid (≈ 5 min
# on 2 cores), then scripts/demo_summary.py: per method where the late env steps went (the top level,
# replayed and risky events). Set-up as make setup's: pip and the release build at once.
MODEL := models/psc_anymal_d_fixed_task_seed13_it3000
demo:
	@start=$$(date +%s); $(MAKE) --no-print-directory demo-all; rc=$$?; \
	echo "make demo: $$(( $$(date +%s) - start )) s in all (exit $$rc)"; exit $$rc

demo-all: demo-setup
	$(PSC) sweep sweeps/demo.toml --out runs
	$(PSC) eval $(MODEL) --out runs/model_eval --set runtime.platform=cpu \
		--set eval.num_envs=200 --set eval.steps=300 --set eval.timeout_s=4
	@$(VENV_PY) scripts/demo_summary.py runs runs/model_eval
	@echo "report: runs/demo/report/report.md"

demo-setup: $(VENV)/bin/python
	@$(MAKE) --no-print-directory -j2 --output-sync=target venv cargo-build

# The whole suite, timed (the budget and how to measure it: docs/testing.md).
test:
	@start=$$(date +%s); $(MAKE) --no-print-directory test-all; rc=$$?; \
	echo "make test: $$(( $$(date +%s) - start )) s in all (exit $$rc)"; exit $$rc

test-all: setup lint test-rust test-python test-integration-slurm

# The Slurm test (fake backend, 150 ms an iteration: 5 % of the CPU over its 46 s) beside the
# integration tests, whose last minute leaves a core idle (docs/testing.md).
test-integration-slurm:
	@$(MAKE) --no-print-directory -j2 --output-sync=target test-integration test-slurm

# The edit-test loop: no root, no apt, no real MJX env (docs/testing.md); make test stays the suite.
# The pipeline tests (which need only the venv) beside the Rust tests in the dev profile (Cargo.toml)
# and then the integration tests on the dev binary.
test-fast:
	@start=$$(date +%s); $(MAKE) --no-print-directory -j2 --output-sync=target test-python-fast test-rust-integration-fast; \
	rc=$$?; \
	echo "make test-fast: $$(( $$(date +%s) - start )) s in all (exit $$rc)"; exit $$rc

# pytest-xdist on every core (`PYTEST_WORKERS=0`: one process). The pipeline tests go out a test file
# per worker at a time (its module fixtures, and so its compiled programs, built once), slow files
# first (conftest.py's order, kept by --no-loadscope-reorder); the integration tests, which share
# nothing but the compilation cache, one test at a time, slow ones first, except that the tests of one
# `xdist_group` run in one worker in turn (the later ones load the first one's programs from the cache).
# At most 4: a worker holds JAX, the MJX env and its compiles (GBs); few files are long enough to gain from more.
PYTEST_WORKERS ?= $(shell n=$$(nproc 2>/dev/null || echo 1); [ $$n -gt 4 ] && n=4; echo $$n)
XDIST_ON := $(if $(filter 0,$(PYTEST_WORKERS)),,-n $(PYTEST_WORKERS))
XDIST := $(if $(XDIST_ON),$(XDIST_ON) --dist loadfile --no-loadscope-reorder)
XDIST_INTEGRATION := $(if $(XDIST_ON),$(XDIST_ON) --dist loadgroup)

# Format, Rust lints as errors, Python bug-level lints (ruff.toml, rustfmt.toml).
lint: venv
	cargo fmt --check
	cargo clippy --release --locked --all-features --all-targets -- -D warnings
	$(VENV)/bin/ruff check jax_pipeline scripts tests

# OSMesa, MuJoCo's software GL backend, for the render tests (`psc play --video` on a CPU machine):
# installed from Debian packages when the library is missing (needs root or sudo), else nothing.
RENDER_PACKAGES := libosmesa6 libgl1-mesa-dri
render-deps:
	@if { ldconfig -p 2>/dev/null || /sbin/ldconfig -p; } | grep -q 'libOSMesa\.so'; then :; \
	else echo "installing $(RENDER_PACKAGES) (OSMesa for the render tests)"; \
		SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
		$$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $(RENDER_PACKAGES); fi

# strace, for the fault-injection test (tests/test_fault_injection.py: SIGKILL and ENOSPC at every
# file-system call of `psc train`/`resume`), which fails without it: installed from the Debian
# package when missing (needs root or sudo), else nothing.
test-deps:
	@if command -v strace >/dev/null 2>&1 || [ -x /usr/bin/strace ]; then :; \
	else echo "installing strace (for tests/test_fault_injection.py)"; \
		SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
		$$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq strace; fi

# All features: the fake-backend loop tests and the embedded-Python tests (which must not skip).
test-rust: build
	PSC_REQUIRE_PYTHON_TESTS=1 PSC_TEST_VENV=$(CURDIR)/$(VENV) $(TEST_XLA_ENV) cargo test --release --locked --all-features

# The edit-test loop's Rust: the dev profile (Cargo.toml: dependencies optimized, built once; psc at
# opt-level 1, incremental), so an edit rebuilds in about half a minute, not the release build's two
# and a half; `make test` keeps the release build CI ships.
DEV_PSC := $(CARGO_TARGET_DIR)/debug/psc
dev-build: venv
	MAKEFLAGS= MFLAGS= cargo build --locked

test-rust-integration-fast: test-rust-fast
	@$(MAKE) --no-print-directory test-integration-fast

test-rust-fast: venv
	MAKEFLAGS= MFLAGS= PSC_REQUIRE_PYTHON_TESTS=1 PSC_TEST_VENV=$(CURDIR)/$(VENV) \
		$(TEST_XLA_ENV) cargo test --locked --all-features

test-python: venv render-deps
	cd jax_pipeline && $(TEST_JAX_ENV) $(VENV_PY) -m pytest -q $(XDIST) tests

test-python-fast: venv
	cd jax_pipeline && $(TEST_JAX_ENV) $(VENV_PY) -m pytest -q $(XDIST) -m "not slow" tests

# The real binary driving real CPU JAX (and the fake backend under strace: test-deps). `-P`: don't
# put the cwd on sys.path (the repo's jax_pipeline/ project dir would shadow the installed package).
test-integration: build render-deps test-deps
	PSC_BIN=$(PSC) $(TEST_JAX_ENV) $(VENV_PY) -P -m pytest -q $(XDIST_INTEGRATION) tests --ignore=tests/slurm

# The fake-backend and config tests (no XLA compile), the strace test only where strace is there
# (test-fast installs nothing).
HAVE_STRACE := $(shell command -v strace 2>/dev/null || ls /usr/bin/strace 2>/dev/null)
test-integration-fast: dev-build
	@$(if $(HAVE_STRACE),:,echo "strace is not installed: leaving out tests/test_fault_injection.py (make test-deps)")
	PSC_BIN=$(DEV_PSC) $(TEST_JAX_ENV) $(VENV_PY) -P -m pytest -q $(XDIST_INTEGRATION) -m "not slow" tests --ignore=tests/slurm \
		$(if $(HAVE_STRACE),,--ignore=tests/test_fault_injection.py)

# Slurm, its accounting daemon and database, installed once (a no-op when they are there).
SLURM_PACKAGES := slurmctld slurmd slurmdbd slurm-client munge mariadb-server
SUDO := $(if $(filter 0,$(shell id -u)),,sudo)
slurm-packages:
	@n=$$(dpkg-query -W -f='$${db:Status-Status}\n' $(SLURM_PACKAGES) 2>/dev/null | grep -cx installed); \
	if [ "$$n" != $(words $(SLURM_PACKAGES)) ]; then \
		$(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get update -q && \
		$(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
			$(SLURM_PACKAGES); \
	fi

# tests/slurm/cluster.sh starts a private single-node Slurm (as root: slurmd runs the jobs) and
# stops it at the end; no cache or bytecode is written into the checkout by the root process.
test-slurm: build slurm-packages
	$(SUDO) env PSC_BIN=$(PSC) PYTHONDONTWRITEBYTECODE=1 $(VENV_PY) -P -m pytest -q -p no:cacheprovider \
		tests/slurm

clean:
	rm -rf $(CARGO_TARGET_DIR) $(VENV) .cache runs

# GPU check (docs/gpu.md): wheels for the GPU machine's Python 3.12 in .whl/ and the release
# binary in .gpu/psc; both are git-ignored and carried to the device machine with the working tree.
# mujoco 4.x is split: `mujoco` (the import shim) + `mujoco-core` (the bindings); mujoco-studio (the
# viewer) is left out. warp-lang (~143 MiB, over one call's carry) goes by scripts/gpu_carry_wheel.sh.
GPU_WHEELS := mujoco==4.2.0 mujoco-core==4.2.0 mujoco-mjx==4.2.0 brax==0.14.2 flask flask-cors jaxopt ml-collections \
	tensorboardx trimesh glfw pyopengl websockets itsdangerous blinker
gpu-bundle: build
	mkdir -p .whl .gpu
	$(VENV_PY) -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
		--platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
		--platform manylinux2014_x86_64 --platform manylinux1_x86_64 --platform any -d .whl $(GPU_WHEELS)
	cp $(PSC) .gpu/psc && strip .gpu/psc
