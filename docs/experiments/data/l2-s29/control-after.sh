#!/bin/bash
# Session 29: the cloning-continued control for sft-ppo.sh's SFT (data/l2-s24/control.sh at
# 1e-5 from checkpoint 500 to the PPO arm's 186,880 env steps, session 25's control
# settings), started once the SFT run and the rung-3 run beside it have ended, so at most two
# runs share the cores. Usage: control-after.sh BINARY NAME SEED [KEY=VALUE ...].
cd /work/main
bin=$1 name=$2 seed=$3
shift 3
export RUNS=${RUNS:-runs/l2s29}
until grep -q "$name-sft-s$seed rc=" $RUNS/commands.txt 2>/dev/null &&
  grep -q "outcome-s0 rc=" runs/l3s29/commands.txt 2>/dev/null; do sleep 20; done
ckpt=$RUNS/$name-sft-s$seed/checkpoints/checkpoint-000500.safetensors
[ -f $ckpt ] || { echo "no $ckpt" >> $RUNS/commands.txt; exit 1; }
bash docs/experiments/data/l2-s24/control.sh $bin $RUNS/cfg/l2.toml $name-ctrl $seed $ckpt \
  train.total_steps=186880 learner.trainer.ppo.num_minibatches=4 "$@"
