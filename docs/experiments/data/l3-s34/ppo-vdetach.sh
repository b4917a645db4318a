#!/bin/bash
# Session 34: once the recipe's PPO arm (arms.sh, run ppo-sSEED) has ended, the same PPO phase
# from the same SFT checkpoint with the value loss kept off the trunk in PPO too
# (learner.trainer.ppo.value_grad_to_trunk=false), as the SFT cloned. EPISODES per split in
# the final table: seed 0's pilot ran with 200 to fit the session (failing rung-3 policies
# play ~75 of 80 steps), seed 1 with the standard 500.
# Usage: ppo-vdetach.sh BINARY SEED CFG_DIR [EPISODES, default 200].
cd /work/main
bin=$1 seed=$2 cfg=$3 episodes=${4:-200}
export RUNS=runs/l3s34
while pgrep -f "run.dir=$RUNS/ppo-s$seed " > /dev/null; do sleep 20; done
bash docs/experiments/data/l2-s24/arm.sh $bin $cfg/l3-cpu.toml ppo-vdetach $seed \
  $RUNS/sft-vdetach-s0/checkpoints/checkpoint-000500.safetensors \
  learner.trainer.ppo.value_grad_to_trunk=false train.eval_episodes=$episodes
