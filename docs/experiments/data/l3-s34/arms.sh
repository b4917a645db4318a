#!/bin/bash
# Session 34: once the SFT (sft.sh BIN sft-vdetach 0 ...) has written its checkpoint 500 (its
# final evaluation may still be running), that checkpoint goes
# into the recipe's PPO phase (data/l3-s24/l3-cpu.toml: 2 critic + 58 PPO updates of 1,024
# steps, KL 0.1, to 125,440 env steps; data/l2-s24/arm.sh) and into cloning continued at
# 1e-5 to the same env steps (data/l2-s24/control.sh, 4 minibatches), side by side. CFG_DIR
# holds configs/l3.toml as of e6717da (cloning keeps the value loss off the trunk, as the
# SFT's override did; PPO keeps it on).
# Usage: arms.sh BINARY SEED CFG_DIR.
cd /work/main
bin=$1 seed=$2 cfg=$3
export RUNS=runs/l3s34
ckpt=$RUNS/sft-vdetach-s0/checkpoints/checkpoint-000500.safetensors
# The checkpoint is written to a temporary file and renamed.
while [ ! -f $ckpt ]; do sleep 20; done
bash docs/experiments/data/l2-s24/arm.sh $bin $cfg/l3-cpu.toml ppo $seed $ckpt &
sleep 30
bash docs/experiments/data/l2-s24/control.sh $bin $cfg/l3-cpu.toml ctrl $seed $ckpt \
  train.total_steps=125440 learner.trainer.ppo.num_minibatches=4 &
wait
