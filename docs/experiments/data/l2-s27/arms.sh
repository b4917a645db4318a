#!/bin/bash
# Session 27: rung 2 with the search line on (`sim.view.search_text`): once recipe.sh's SFT
# checkpoint (update 500) of `search-s0` exists, its own PPO phase goes on (seed 0) while
# this starts cloning continued (seed 0) beside it, then evaluates the SFT checkpoint; when
# both seed-0 arms end, PPO and cloning continued with seed 1 from the same checkpoint.
# Usage: arms.sh BINARY (BINARY.commit names its commit).
bin=$1
export RUNS=runs/l2s27
s24=docs/experiments/data/l2-s24
ckpt=$RUNS/search-s0-sft500/checkpoint-000500.safetensors
until [ -f $ckpt ]; do sleep 20; done
sleep 5
on=sim.view.search_text=true
ctrl=(train.total_steps=186880 learner.trainer.ppo.num_minibatches=4 $on)
bash $s24/control.sh $bin configs/l2.toml ctrl 0 $ckpt "${ctrl[@]}" &
c0=$!
bash $s24/eval-sft.sh $bin search 0
wait $c0
while pgrep -f "run.dir=$RUNS/search-s0 " > /dev/null; do sleep 20; done
bash $s24/arm.sh $bin configs/l2.toml ppo 1 $ckpt $on &
bash $s24/control.sh $bin configs/l2.toml ctrl 1 $ckpt "${ctrl[@]}"
wait
