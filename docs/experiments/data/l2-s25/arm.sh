#!/bin/bash
# Session 25: session 24's arm.sh with the run directory runs/l2s25; same usage.
RUNS=runs/l2s25 exec "$(dirname "$0")/../l2-s24/arm.sh" "$@"
