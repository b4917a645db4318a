#!/bin/bash
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
cmd=(/tmp/askact-s19 train --config /tmp/cfgs19/l2.toml --set run.dir=runs/l2s19/sft
  --set learner.resume=runs/l2sft/checkpoints/checkpoint-000300.safetensors
  --set learner.trainer.warm_start_updates=500 --set train.total_steps=64000
  --set learner.source.eval_every=100 --set train.eval_episodes=500)
echo "$(date -u +%FT%TZ) ${cmd[*]}" >> runs/l2s19/commands.txt
"${cmd[@]}" > runs/l2s19/sft.out 2>&1
echo "$(date -u +%FT%TZ) sft rc=$? $(grep -o 'fnv1a64:[0-9a-f]*' runs/l2s19/sft/logs/roles/broker.toml | head -1)" >> runs/l2s19/commands.txt
