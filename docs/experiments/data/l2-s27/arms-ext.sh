#!/bin/bash
# Session 27: session 25's long PPO arms and their controls (two seeds each, from session
# 23's sftmb4 checkpoint) run on for the same env steps again: PPO from its update 620
# (118 PPO updates) for 120 more, cloning continued from its update 1460 for 960 more,
# both to 309,760 env steps, with session 25's binary (af0b4ed) and config. Seed 0's pair
# first, then seed 1's. Usage: arms-ext.sh BINARY (BINARY.commit names its commit).
bin=$1
export RUNS=runs/l2s27
s24=docs/experiments/data/l2-s24
cfg=runs/l2s24/cfg-af0b4ed/l2.toml
steps=train.total_steps=309760
for seed in 0 1; do
  bash $s24/arm.sh $bin $cfg ppoext $seed \
    runs/l2s25/ppolong-s$seed/checkpoints/checkpoint-000620.safetensors $steps &
  bash $s24/control.sh $bin $cfg ctrlext $seed \
    runs/l2s25/ctrllong-s$seed/checkpoints/checkpoint-001460.safetensors $steps \
    learner.trainer.ppo.num_minibatches=4
  wait
done
