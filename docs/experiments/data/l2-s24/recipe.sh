#!/bin/bash
# Session 24: configs/l2.toml's whole recipe in one command (500 cloning updates with 4
# minibatches, 2 critic, 58 PPO: 125,440 env steps), with a chosen release binary
# (BINARY.commit names its commit). Checkpoint 500 (the SFT) is copied to NAME-sSEED-sft500/
# when it appears, since retention keeps only the newest few and the best.
# Usage: recipe.sh BINARY NAME SEED [KEY=VALUE ...]; one run, in the foreground.
# RUNS (default runs/l2s24) is the directory of the runs and of commands.txt.
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
cd /work/main
bin=$1 name=$2 seed=$3
shift 3
sets=()
for kv in "$@"; do sets+=(--set "$kv"); done
runs=${RUNS:-runs/l2s24}
mkdir -p $runs
d=$runs/$name-s$seed
rm -rf $d $d-sft500
cmd=($bin train --config configs/l2.toml --set run.dir=$d --set run.seed=$seed
  --set train.eval_episodes=500 "${sets[@]}")
echo "$(date -u +%FT%TZ) binary from $(cat $bin.commit): ${cmd[*]}" >> $runs/commands.txt
"${cmd[@]}" > $d.out 2>&1 &
train=$!
sft=$d/checkpoints/checkpoint-000500.safetensors
while kill -0 $train 2>/dev/null; do
  if [ -f $sft ] && [ ! -d $d-sft500 ]; then mkdir -p $d-sft500 && cp $sft $d-sft500/; fi
  sleep 5
done
wait $train
echo "$(date -u +%FT%TZ) $d rc=$? $(grep -o 'fnv1a64:[0-9a-f]*' $d/logs/roles/broker.toml | head -1)" >> $runs/commands.txt
