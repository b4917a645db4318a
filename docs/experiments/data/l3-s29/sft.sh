#!/bin/bash
# Session 29: session 26's rung-3 SFT (data/l3-s24/l3-cpu.toml, 500 cloning updates of 16 envs
# x 8 steps with 4 minibatches) with extra overrides, e.g. sim.view.outcome_text=true, and a
# 500-episode-per-split final eval. Usage: sft.sh BINARY NAME SEED [KEY=VALUE ...]; one run, in
# the foreground. BINARY.commit names its commit; RUNS (default runs/l3s29) holds the runs.
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
cd /work/main
bin=$1 name=$2 seed=$3
shift 3
sets=()
for kv in "$@"; do sets+=(--set "$kv"); done
runs=${RUNS:-runs/l3s29}
mkdir -p $runs/cfg
cp configs/default.toml configs/l3.toml docs/experiments/data/l3-s24/l3-cpu.toml $runs/cfg/
d=$runs/$name-s$seed
rm -rf $d
cmd=($bin train --config $runs/cfg/l3-cpu.toml --set run.dir=$d --set run.seed=$seed
  --set train.total_steps=64000 --set train.eval_episodes=500 --set learner.source.eval_every=100
  "${sets[@]}")
echo "$(date -u +%FT%TZ) binary from $(cat $bin.commit): ${cmd[*]}" >> $runs/commands.txt
"${cmd[@]}" > $d.out 2>&1
echo "$(date -u +%FT%TZ) $d rc=$? $(grep -o 'fnv1a64:[0-9a-f]*' $d/logs/roles/broker.toml | head -1)" >> $runs/commands.txt
