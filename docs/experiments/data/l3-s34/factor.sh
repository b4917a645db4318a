#!/bin/bash
# Session 34: session 33's factor runs (../l3-s33/factor.sh: data/l3-s24/l3-cpu.toml's cloning
# phase for 200 updates, with overrides) into runs/l3s34 unless RUNS says otherwise.
# Usage: factor.sh BINARY NAME SEED [KEY=VALUE ...]; one run, in the foreground.
export RUNS=${RUNS:-runs/l3s34}
exec bash "$(dirname "$0")/../l3-s33/factor.sh" "$@"
