#!/bin/bash
# Session 26: session 24's arm.sh (the recipe's PPO phase resumed from an SFT checkpoint),
# writing to runs/l2s26. Usage as there: arm.sh BINARY CONFIG NAME SEED CHECKPOINT [KEY=VALUE ...]
RUNS=runs/l2s26 exec /work/main/docs/experiments/data/l2-s24/arm.sh "$@"
