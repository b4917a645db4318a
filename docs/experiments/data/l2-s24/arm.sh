#!/bin/bash
# Session 24: the recipe's PPO phase (2 critic + 58 PPO updates, KL 0.1: 61,440 env steps)
# resumed from an SFT checkpoint at update 500, as data/l2-s23/arms.sh ran it, with a
# chosen binary and config (BINARY.commit names the commit it was built from).
# Usage: arm.sh BINARY CONFIG NAME SEED CHECKPOINT [KEY=VALUE ...]; one run, in the foreground.
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
cd /work/main
bin=$1 cfg=$2 name=$3 seed=$4 ckpt=$5
shift 5
sets=()
for kv in "$@"; do sets+=(--set "$kv"); done
runs=${RUNS:-runs/l2s24}
mkdir -p $runs
d=$runs/$name-s$seed
rm -rf $d
cmd=($bin train --config $cfg --set learner.resume=$ckpt --set run.dir=$d --set run.seed=$seed
  --set train.eval_episodes=500 "${sets[@]}")
echo "$(date -u +%FT%TZ) binary from $(cat $bin.commit): ${cmd[*]}" >> $runs/commands.txt
"${cmd[@]}" > $d.out 2>&1
echo "$(date -u +%FT%TZ) $d rc=$? $(grep -o 'fnv1a64:[0-9a-f]*' $d/logs/roles/broker.toml | head -1)" >> $runs/commands.txt
