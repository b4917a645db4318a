#!/bin/bash
# Session 33-34: which part of rung 3 stops cloning. data/l3-s24/l3-cpu.toml's cloning phase for
# 200 updates of 16 envs x 8 steps (train.total_steps=25600), held-out (50 unseen-scenes
# episodes) every 50 updates, 100 episodes per split at the end, with overrides.
# Usage: factor.sh BINARY NAME SEED [KEY=VALUE ...]; one run, in the foreground.
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
cd /work/main
bin=$1 name=$2 seed=$3
shift 3
runs=${RUNS:-runs/l3s34}
d=$runs/$name-s$seed
rm -rf $d
cmd=($bin train --config $runs/cfg/l3-cpu.toml --set run.dir=$d --set run.seed=$seed
  --set train.total_steps=25600 --set train.eval_episodes=100 --set learner.source.eval_every=50)
for kv in "$@"; do cmd+=(--set "$kv"); done
echo "$(date -u +%FT%TZ) binary from $(cat $bin.commit): ${cmd[*]}" >> $runs/commands.txt
"${cmd[@]}" > $d.out 2>&1
rc=$?
echo "$(date -u +%FT%TZ) $d rc=$rc $(grep -o 'fnv1a64:[0-9a-f]*' $d/logs/roles/broker.toml | head -1)" >> $runs/commands.txt
