#!/bin/bash
# Session 34: rung 3's SFT as data/l3-s26/sft.sh (data/l3-s24/l3-cpu.toml's 500 cloning updates
# of 16 envs x 8 steps with 4 minibatches, train.total_steps=64000, 500 episodes per split at the
# end), with overrides (session 34: learner.trainer.ppo.value_grad_to_trunk=false). It is
# factor.sh with the SFT's length; a later --set wins. commands.txt has the exact command of
# session 34's SFT (one --set per key).
# Usage: sft.sh BINARY NAME SEED [KEY=VALUE ...]; one run, in the foreground.
bin=$1 name=$2 seed=$3
shift 3
exec bash "$(dirname "$0")/factor.sh" "$bin" "$name" "$seed" train.total_steps=64000 \
  train.eval_episodes=500 learner.source.eval_every=100 "$@"
