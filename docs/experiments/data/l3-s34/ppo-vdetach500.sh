#!/bin/bash
# Session 34: ppo-vdetach.sh's arm with the standard 500 episodes per split at the end, once
# the recipe's PPO arm of the same seed has ended. Usage: ppo-vdetach500.sh BINARY SEED CFG_DIR.
cd /work/main
bin=$1 seed=$2 cfg=$3
export RUNS=runs/l3s34
while pgrep -f "run.dir=$RUNS/ppo-s$seed " > /dev/null; do sleep 20; done
bash docs/experiments/data/l2-s24/arm.sh $bin $cfg/l3-cpu.toml ppo-vdetach $seed \
  $RUNS/sft-vdetach-s0/checkpoints/checkpoint-000500.safetensors \
  learner.trainer.ppo.value_grad_to_trunk=false
