# The commands the README names. Everything installs what it needs into .venv.
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
SYSTEM ?= cartpole
STAMP := $(VENV)/.deps-stamp
RUNTIME_STAMP := $(VENV)/.runtime-stamp
DOCS_STAMP := $(VENV)/.docs-stamp
# PyTorch's own index for torch alone, e.g. https://download.pytorch.org/whl/cpu for its CPU
# build on a machine without a GPU (docs/install.md). Empty: torch comes from PyPI with the
# training package, as in CI.
TORCH_INDEX ?=
TORCH_PIN := $(shell sed -n 's/^ *"\(torch==[^"]*\)".*/\1/p' training/pyproject.toml)

.PHONY: own-system pendulum setup build demo docs test test-fast test-rust test-python lint-rust lint-python test-wheel build-runtime bench lint clean models seeds study l2-study eps-study sweep-study

# The engine's runtime only (what `make demo` needs): maturin to build it, its dependencies
# and the plot extra. No torch.
$(RUNTIME_STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PIP) install -q -U pip
	$(PIP) install -q "maturin>=1.9.4,<2" "numpy>=1.24" "gymnasium>=1.0" "matplotlib>=3.7" "tqdm>=4.66"
	touch $(RUNTIME_STAMP)

# The documentation tools (requirements-docs.txt, pinned); the tests read docstrings with them.
$(DOCS_STAMP): $(RUNTIME_STAMP) requirements-docs.txt
	$(PIP) install -q -r requirements-docs.txt
	touch $(DOCS_STAMP)

# Everything for the tests: dev tools, doc tools and the training package (with its pinned torch).
$(STAMP): $(RUNTIME_STAMP) $(DOCS_STAMP) pyproject.toml training/pyproject.toml requirements-dev.txt
	$(PIP) install -q -r requirements-dev.txt
	$(if $(TORCH_INDEX),$(PIP) install -q --index-url $(TORCH_INDEX) "$(TORCH_PIN)")
	$(PIP) install -q -e ./training
	touch $(STAMP)

setup: $(STAMP)

# Release build of the Rust extension into the venv (maturin; debug Clarabel is slow).
build: setup
	VIRTUAL_ENV=$(abspath $(VENV)) $(PY) -m maturin develop --release -q

build-runtime: $(RUNTIME_STAMP)
	VIRTUAL_ENV=$(abspath $(VENV)) $(PY) -m maturin develop --release -q

# The main job on the shipped models (engine and runtime dependencies only).
demo: build-runtime
	$(VENV)/bin/mako demo --system $(SYSTEM) --force

# Bring your own system: examples/own_system end to end (collect, train on CPU, control).
own-system: build
	$(PY) examples/own_system/run.py --out runs/own_system

# Gymnasium's Pendulum-v1 as it comes: collect, train, tune, evaluate against the LQR
pendulum: build
	$(PY) examples/pendulum/run.py --out runs/pendulum

# The guides and the API reference into site/ (mkdocs.yml). --strict: a broken reference, a
# docstring griffe cannot parse or a dead link between the guides fails. The reference is read
# from the source statically: no build of the extension needed.
docs: $(DOCS_STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict

test-rust:
	cargo test -p mako-core --quiet

test-python: build
	$(PY) -m pytest tests training/tests -p no:cacheprovider; rc=$$?; [ $$rc -eq 5 ] && rc=0; exit $$rc
	cd /tmp && $(abspath $(PY)) -m mypy.stubtest mako_rs._core

# The everyday check while working: pytest without the tests marked slow (under 2 min on 2
# cores). `make test` runs everything, as CI does. Exit 5 (nothing collected) is no failure.
test-fast: build
	$(PY) -m pytest tests training/tests -m "not slow" -p no:cacheprovider; rc=$$?; [ $$rc -eq 5 ] && rc=0; exit $$rc

# The wheel in a fresh venv without torch, from outside the repository.
test-wheel: build
	PY=$(abspath $(PY)) bash .ci/test-wheel.sh

# Formatting and lints of the Rust workspace (part of the suite).
lint-rust:
	cargo fmt --all --check
	cargo clippy -p mako-core -p mako-py --all-targets --quiet -- -D warnings

# Python lints: ruff, pinned in requirements-dev.txt, with the rules of pyproject.toml's [tool.ruff].
lint-python: $(STAMP)
	$(VENV)/bin/ruff check python training tests benchmarks

# The whole suite: Rust format/lints, Python lints, the docs (strict), unit/integration/property
# tests, then pytest on the installed package.
test: lint-rust lint-python docs test-rust test-python test-wheel

bench: build
	cargo run -p mako-core --release --example bench_mpc
	$(PY) benchmarks/bench_step.py

lint: lint-python
	cargo clippy -p mako-core -p mako-py -- -D warnings

clean:
	rm -rf $(VENV) target site

# Rebuild the shipped models (python/mako_rs/models) from scratch: datasets (SPEC §2,
# seed 0; DeSKO: nominal parameters only, as many windows as MAKO gets in total, seed 1),
# then the quick preset, seed 0. Takes ~15 min on 2 idle cores. The adaptation options: the
# GRN's are tuned in closed loop (mako tune, recorded in the file); the cartpole and the reactor
# keep the paper's hand-chosen ones (--tune none), for the reasons measured in docs/results.md,
# "Tuned adaptation options for the shipped GRN". Then the recommended controller is chosen
# (`mako tune`, --law auto: the law and its options, after `mako lift`; ~6 min for the three).
PRESET ?= quick
# shell: $$tune for system $$s (the closed-loop tuning is adopted for the GRN only)
TUNE_OF_S = tune=none; [ $$s = grn ] && tune=closed-loop
models: build
	mkdir -p data runs/$(PRESET)
	for s in cartpole grn reactor_separator; do \
	  tw=500000; vw=50000; $(TUNE_OF_S); [ $$s = reactor_separator ] && tw=1000000 && vw=100000; \
	  test -f data/$$s.npz || $(VENV)/bin/mako dataset $$s --out data/$$s.npz --seed 0; \
	  test -f data/$${s}_nominal.npz || $(VENV)/bin/mako dataset $$s --nominal --out data/$${s}_nominal.npz \
	    --train-windows $$tw --val-windows $$vw --test-windows $$vw --seed 1; \
	  $(VENV)/bin/mako-train $$s --data data/$$s.npz --out runs/$(PRESET) --preset $(PRESET) --seed 0 --tune $$tune \
	    --choose none || exit 1; \
	  $(VENV)/bin/mako lift runs/$(PRESET)/$${s}_mako.safetensors || exit 1; \
	  $(VENV)/bin/mako tune runs/$(PRESET)/$${s}_mako.safetensors --no-progress || exit 1; \
	  $(VENV)/bin/mako-train $$s --kind desko --data data/$${s}_nominal.npz --out runs/$(PRESET) --preset $(PRESET) --seed 0 || exit 1; \
	  for k in mako desko; do \
	    cp runs/$(PRESET)/$${s}_$$k.safetensors runs/$(PRESET)/$${s}_$$k.json python/mako_rs/models/; \
	    cp runs/$(PRESET)/$${s}_$$k.png python/mako_rs/models/$${s}_$${k}_curves.png; \
	  done; \
	done

# The study of docs/results.md: every system, all methods, 10 episodes per setting, the five
# training seeds (runs/seed0 = the shipped models, `make seeds` the others), default solver.
# MAKO-RLS (the rls law) runs too: it needs the lifted files that `make models seeds` write.
STUDY_SEEDS ?= 0 1 2 3 4
comma := ,
study: build
	mkdir -p runs/seed0 && cp python/mako_rs/models/*_mako.* python/mako_rs/models/*_desko.* runs/seed0/
	$(VENV)/bin/mako eval all --episodes 10 --force --out docs/results --methods mako,mako_robust,mako_frozen,desko,mako_rls \
	  --mako-model $(subst $(eval) ,$(comma),$(foreach S,$(STUDY_SEEDS),runs/seed$(S)/{system}_mako.safetensors)) \
	  --desko-model $(subst $(eval) ,$(comma),$(foreach S,$(STUDY_SEEDS),runs/seed$(S)/{system}_desko.safetensors))

# The encoder-L2 study (docs/studies/l2.md): l2 in {0, 1e-4, 1e-3} x seeds 0-2 per system (the
# system's default l2 is runs/seedS; the others runs/l2_VALUE/seedS), then the closed loop.
L2_SEEDS ?= 0 1 2
l2-study: build
	for S in $(L2_SEEDS); do for s in cartpole grn reactor_separator; do for v in 0 1e-4 1e-3; do \
	  def=1e-3; [ $$s = grn ] && def=0; [ $$v = $$def ] && continue; d=runs/l2_$$v/seed$$S; \
	  test -f $$d/$${s}_mako.safetensors || $(VENV)/bin/mako-train $$s --data data/$$s.npz --out $$d --preset $(PRESET) \
	    --seed $$S --quiet --set mako.l2=$$v || exit 1; \
	done; done; done
	$(PY) benchmarks/l2_study.py --out docs/studies

# The robust law's noise sets (docs/studies/robust_law.md), on the study's seeds 0-2.
eps-study: build
	$(PY) benchmarks/eps_study.py --out docs/studies

# The sweep study of docs/sweeps.md: ε_w × ε_v × α for MAKO-Robust on GRN and the reactor,
# seeds 0-2 (runs/seedS, `make seeds`), then its tables and heat map. BACKEND=ray for Ray.
BACKEND ?= local
sweep-study: build
	$(VENV)/bin/mako sweep examples/sweeps/eps_alpha.toml --out results/sweeps/eps_alpha --backend $(BACKEND)
	$(PY) benchmarks/sweep_study.py results/sweeps/eps_alpha --docs docs/sweeps

# Extra training seeds for the multi-seed evaluation of docs/results.md (not shipped):
# runs/seed$S/{system}_{kind}.safetensors, same datasets and preset as the shipped models; the
# MAKO files lifted (`mako lift`) as the shipped ones are, so that `mako_rls` runs on them.
SEEDS ?= 1 2 3 4
seeds: build
	for S in $(SEEDS); do for s in cartpole grn reactor_separator; do \
	  $(TUNE_OF_S); \
	  $(VENV)/bin/mako-train $$s --data data/$$s.npz --out runs/seed$$S --preset $(PRESET) --seed $$S --quiet --tune $$tune \
	    --choose none || exit 1; \
	  $(VENV)/bin/mako lift runs/seed$$S/$${s}_mako.safetensors || exit 1; \
	  $(VENV)/bin/mako tune runs/seed$$S/$${s}_mako.safetensors --no-progress || exit 1; \
	  $(VENV)/bin/mako-train $$s --kind desko --data data/$${s}_nominal.npz --out runs/seed$$S --preset $(PRESET) --seed $$S --quiet || exit 1; \
	done; done
