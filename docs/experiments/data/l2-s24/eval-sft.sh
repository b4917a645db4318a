#!/bin/bash
# Session 24: 500 held-out episodes per split of a recipe run's SFT checkpoint (update 500,
# copied aside by recipe.sh), with the run's own config and seed.
# Usage: eval-sft.sh BINARY NAME SEED; RUNS (default runs/l2s24) as recipe.sh's.
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
cd /work/main
bin=$1 name=$2 seed=$3
runs=${RUNS:-runs/l2s24}
d=$runs/$name-s$seed
cmd=($bin eval --split all --checkpoint $d-sft500/checkpoint-000500.safetensors
  --config $d/config.toml --seed $seed --episodes 500 --json $d-sft500/eval.json)
echo "$(date -u +%FT%TZ) binary from $(cat $bin.commit): ${cmd[*]}" >> $runs/commands.txt
"${cmd[@]}" > $d-sft500/eval.out 2>&1
echo "$(date -u +%FT%TZ) eval rc=$?" >> $runs/commands.txt
