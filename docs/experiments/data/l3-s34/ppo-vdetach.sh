#!/bin/bash
# Session 34: once the recipe's PPO arm (arms.sh, run ppo-s0) has ended, the same PPO phase
# from the same SFT checkpoint with the value loss kept off the trunk in PPO too
# (learner.trainer.ppo.value_grad_to_trunk=false), as the SFT cloned. A pilot: 200 episodes
# per split at the end, to fit the session (failing rung-3 policies play ~75 of 80 steps).
# Usage: ppo-vdetach.sh BINARY SEED CFG_DIR.
cd /work/main
bin=$1 seed=$2 cfg=$3
export RUNS=runs/l3s34
while pgrep -f "run.dir=$RUNS/ppo-s$seed " > /dev/null; do sleep 20; done
bash docs/experiments/data/l2-s24/arm.sh $bin $cfg/l3-cpu.toml ppo-vdetach $seed \
  $RUNS/sft-vdetach-s0/checkpoints/checkpoint-000500.safetensors \
  learner.trainer.ppo.value_grad_to_trunk=false train.eval_episodes=200
