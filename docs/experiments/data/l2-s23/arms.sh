#!/bin/bash
# Session 23: configs/l2.toml's PPO phase (2 critic + 58 PPO updates, KL 0.1) resumed from a
# cloned checkpoint at update 500, as session 21's arms ran, with session 22's binary
# (/tmp/askact-s22): PPO from the SFT checkpoints that sft.sh writes.
# Usage: arms.sh NAME SEED CHECKPOINT; one run, in the foreground.
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
cd /work/main
name=$1 seed=$2 ckpt=$3
d=runs/l2s23/$name-s$seed
rm -rf $d
cmd=(/tmp/askact-s22 train --config configs/l2.toml --set learner.resume=$ckpt
  --set run.dir=$d --set run.seed=$seed --set train.eval_episodes=500)
echo "$(date -u +%FT%TZ) binary from $(cat /tmp/askact-s22.commit): ${cmd[*]}" >> runs/l2s23/commands.txt
"${cmd[@]}" > $d.out 2>&1
echo "$(date -u +%FT%TZ) $d rc=$? $(grep -o 'fnv1a64:[0-9a-f]*' $d/logs/roles/broker.toml | head -1)" >> runs/l2s23/commands.txt
