#!/bin/bash
# A/B: the same 10 updates (2 critic + 8 PPO) from one checkpoint, truncate_keep 1 vs 0.5.
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
for keep in ${KEEPS:-1.0 0.5}; do
  d=runs/trunc-ab/keep$keep; rm -rf $d
  echo "$(date -u +%FT%TZ) keep=$keep" >> runs/trunc-ab/commands.txt
  /tmp/askact-s19 train --config /tmp/prof/l2.toml --set run.dir=$d \
    --set learner.resume=runs/l2sft/checkpoints/checkpoint-000300.safetensors \
    --set train.total_steps=39680 --set train.eval_episodes=10 \
    --set learner.trainer.warm_start_updates=300 --set learner.trainer.value_warmup_updates=2 \
    --set learner.source.eval_every=100000 --set learner.trainer.ppo.learning_rate=5e-5 \
    --set learner.trainer.policy.truncate_keep=$keep > $d.out 2>&1
  echo "$(date -u +%FT%TZ) keep=$keep rc=$?" >> runs/trunc-ab/commands.txt
done
