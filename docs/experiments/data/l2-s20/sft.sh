#!/bin/bash
# Session 20: rung-2 SFT from scratch, 500 cloning updates (session 14's recipe, truncate_keep 0.5).
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
cd /work/main
cmd=(/tmp/askact-s20 train --config /tmp/cfgs20/l2.toml --set run.dir=runs/l2s20/sft
  --set learner.trainer.warm_start_updates=500 --set train.total_steps=64000
  --set learner.source.eval_every=100 --set train.eval_episodes=500)
echo "$(date -u +%FT%TZ) ${cmd[*]}" >> runs/l2s20/commands.txt
"${cmd[@]}" > runs/l2s20/sft.out 2>&1
echo "$(date -u +%FT%TZ) runs/l2s20/sft rc=$? $(grep -o 'fnv1a64:[0-9a-f]*' runs/l2s20/sft/logs/roles/broker.toml | head -1)" >> runs/l2s20/commands.txt
