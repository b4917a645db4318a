#!/bin/bash
# Session 27: session 25's long PPO arms and their controls (two seeds each, from session
# 23's sftmb4 checkpoint) run on for the same env steps again: PPO from its update 620
# (118 PPO updates) for 120 more, cloning continued from its update 1460 for 960 more,
# both to 309,760 env steps, with session 25's binary (af0b4ed) and config.
# Usage: arms-ext.sh BINARY SEED [ppo|ctrl] (BINARY.commit names its commit); one arm, in
# the foreground. Seed 0's pair ran side by side; then each seed-1 arm started when a
# seed-0 arm ended, the slower control first.
bin=$1 seed=$2 arm=$3
export RUNS=runs/l2s27
s24=docs/experiments/data/l2-s24
cfg=runs/l2s24/cfg-af0b4ed/l2.toml
steps=train.total_steps=309760
if [ "$arm" = ppo ]; then
  bash $s24/arm.sh $bin $cfg ppoext $seed \
    runs/l2s25/ppolong-s$seed/checkpoints/checkpoint-000620.safetensors $steps
else
  bash $s24/control.sh $bin $cfg ctrlext $seed \
    runs/l2s25/ctrllong-s$seed/checkpoints/checkpoint-001460.safetensors $steps \
    learner.trainer.ppo.num_minibatches=4
fi
