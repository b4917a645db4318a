# askact: `make train` runs the main job, `make test` runs every check. Both set up
# the machine first (scripts/setup is idempotent and quiet when nothing is missing).
SHELL := /bin/bash
CARGO ?= cargo
CONFIG ?= configs/default.toml

# lavapipe wants a private runtime dir; torch on 2 cores is fastest with one thread.
export XDG_RUNTIME_DIR := $(shell d=/tmp/askact-xdg-$$(id -u); mkdir -p -m 700 $$d; echo $$d)
export OMP_NUM_THREADS := 1

.PHONY: setup train test bench lint fmt check-libtorch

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

# Each bench measures its baseline in the same run and writes JSON beside the others.
# numpy is only for the habitat-style pickle-pipe baseline (skipped without it).
BENCHES := bench-env bench-render bench-transport bench-learner bench-broker
bench: setup check-libtorch
	@python3 -c "import numpy" 2>/dev/null || python3 -m pip install -q numpy || echo "numpy unavailable: the pickle baseline will be skipped"
	$(CARGO) build --release --quiet
	@mkdir -p runs/bench
	@for b in $(BENCHES); do echo "== $$b"; ./target/release/askact $$b --json runs/bench/$$b.json || exit 1; done

lint:
	$(CARGO) fmt --all --check
	$(CARGO) clippy --workspace --all-targets --quiet -- -D warnings

fmt:
	$(CARGO) fmt --all
