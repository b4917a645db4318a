#!/bin/bash
# Session 23: configs/l2.toml's recipe from scratch in one command (500 cloning updates,
# 2 critic, 58 PPO: 125,440 env steps), with session 22's release binary
# (/tmp/askact-s22, built from the commit named in commands.txt).
# Usage: recipe.sh NAME SEED [KEY=VALUE ...]; one run, in the foreground.
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
cd /work/main
name=$1 seed=$2
shift 2
sets=()
for kv in "$@"; do sets+=(--set "$kv"); done
mkdir -p runs/l2s23
d=runs/l2s23/$name-s$seed
rm -rf $d
cmd=(/tmp/askact-s22 train --config configs/l2.toml --set run.dir=$d --set run.seed=$seed
  --set train.eval_episodes=500 "${sets[@]}")
echo "$(date -u +%FT%TZ) binary from $(cat /tmp/askact-s22.commit): ${cmd[*]}" >> runs/l2s23/commands.txt
"${cmd[@]}" > $d.out 2>&1
echo "$(date -u +%FT%TZ) $d rc=$? $(grep -o 'fnv1a64:[0-9a-f]*' $d/logs/roles/broker.toml | head -1)" >> runs/l2s23/commands.txt
