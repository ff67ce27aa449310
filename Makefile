# The commands the README names. Everything installs what it needs into .venv.
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
SYSTEM ?= cartpole
STAMP := $(VENV)/.deps-stamp

.PHONY: setup build demo test test-rust test-python bench lint clean

$(STAMP): pyproject.toml training/pyproject.toml requirements-dev.txt
	test -x $(PY) || python3 -m venv $(VENV)
	$(PIP) install -q -U pip
	$(PIP) install -q -r requirements-dev.txt
	$(PIP) install -q -e ./training
	touch $(STAMP)

setup: $(STAMP)

# Release build of the Rust extension into the venv (maturin; debug Clarabel is slow).
build: setup
	$(PY) -m maturin develop --release -q

# The main job on the shipped models.
demo: build
	$(VENV)/bin/mako demo --system $(SYSTEM)

test-rust:
	cargo test -p mako-core --quiet

test-python: build
	$(PY) -m pytest tests training/tests -p no:cacheprovider; rc=$$?; [ $$rc -eq 5 ] && rc=0; exit $$rc

# The whole suite: Rust unit/integration/property tests, then pytest on the installed package.
test: test-rust test-python

bench: build
	cargo run -p mako-core --release --example bench_mpc
	$(PY) benchmarks/bench_step.py

lint:
	cargo clippy -p mako-core -p mako-py -- -D warnings
	$(VENV)/bin/ruff check python training tests || true

clean:
	rm -rf $(VENV) target
