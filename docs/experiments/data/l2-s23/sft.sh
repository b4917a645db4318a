#!/bin/bash
# Session 23: configs/l2.toml's cloning phase alone (500 updates, 64,000 env steps) with
# KEY=VALUE overrides, e.g. learner.trainer.ppo.num_minibatches=4 (session 20's SFT ran
# with 4 minibatches per cloning update; configs/l2.toml's PPO value of 8 also applies to
# cloning). Session 22's release binary (/tmp/askact-s22). One run, in the foreground.
# Usage: sft.sh NAME SEED [KEY=VALUE ...]
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
cd /work/main
name=$1 seed=$2
shift 2
sets=()
for kv in "$@"; do sets+=(--set "$kv"); done
d=runs/l2s23/$name-s$seed
rm -rf $d
cmd=(/tmp/askact-s22 train --config configs/l2.toml --set run.dir=$d --set run.seed=$seed
  --set train.total_steps=64000 --set train.eval_episodes=500 "${sets[@]}")
echo "$(date -u +%FT%TZ) binary from $(cat /tmp/askact-s22.commit): ${cmd[*]}" >> runs/l2s23/commands.txt
"${cmd[@]}" > $d.out 2>&1
echo "$(date -u +%FT%TZ) $d rc=$? $(grep -o 'fnv1a64:[0-9a-f]*' $d/logs/roles/broker.toml | head -1)" >> runs/l2s23/commands.txt
