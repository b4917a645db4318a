# askact: `make train` runs the main job, `make test` runs every check. Both set up
# the machine first (scripts/setup is idempotent and quiet when nothing is missing).
SHELL := /bin/bash
CARGO ?= cargo
CONFIG ?= configs/default.toml

# lavapipe wants a private runtime dir; torch on 2 cores is fastest with one thread.
export XDG_RUNTIME_DIR := $(shell d=/tmp/askact-xdg-$$(id -u); mkdir -p -m 700 $$d; echo $$d)
export OMP_NUM_THREADS := 1

.PHONY: setup train test fuzz bench lint fmt check-libtorch

setup:
	@scripts/setup

# An exported LIBTORCH wins over the repository's copy; say so before cargo fails.
check-libtorch:
	@if [ -n "$$LIBTORCH" ] && [ ! -f "$$LIBTORCH/lib/libtorch_cpu.so" ]; then \
		echo "error: LIBTORCH=$$LIBTORCH has no lib/libtorch_cpu.so; unset LIBTORCH to use .libtorch/torch (make setup installs it)"; exit 1; fi

train: setup check-libtorch
	$(CARGO) run --quiet -- train --config $(CONFIG) $(ARGS)

test: setup check-libtorch lint
	$(CARGO) test --workspace --all-targets --no-fail-fast

# The property-based fuzzers of the parsers (actions, questions, episode files, judge
# replies, episode logs, configs), longer than in `make test`: `make fuzz CASES=100000`.
# A failure is saved under proptest-regressions/ (commit it) and replayed first.
CASES ?= 20000
fuzz: setup check-libtorch
	PROPTEST_CASES=$(CASES) $(CARGO) test --workspace --lib --bins fuzz

# `askact bench all` measures every target beside a baseline from the same run, prints
# the Markdown and writes runs/bench/bench-all.{md,json} and the transport plot.
# `make bench BENCH=e2e` runs one target (transport env render learner broker e2e).
# numpy is only for the habitat-style pickle-pipe baseline: a private copy goes to
# target/pydeps when the system has none (skipped, with a note, if pip cannot fetch it).
BENCH ?= all
PYDEPS := $(CURDIR)/target/pydeps
bench: setup check-libtorch
	@python3 -c "import numpy" 2>/dev/null || PYTHONPATH=$(PYDEPS) python3 -c "import numpy" 2>/dev/null \
		|| python3 -m pip install -q --disable-pip-version-check --target $(PYDEPS) numpy \
		|| echo "numpy unavailable: the pickle baseline will be skipped"
	$(CARGO) build --release --quiet
	PYTHONPATH=$(PYDEPS)$${PYTHONPATH:+:$$PYTHONPATH} ./target/release/askact bench $(BENCH) --out runs/bench $(ARGS)

lint:
	python3 scripts/check_layout.py
	$(CARGO) fmt --all --check
	$(CARGO) clippy --workspace --all-targets --quiet -- -D warnings

fmt:
	$(CARGO) fmt --all
