#!/bin/bash
# Session 21: one change at a time from session 20's PPO arm (ppo0: 1,024 env steps per
# update, KL 1 to SFT, target KL .02, 2.5e-4, 2 critic + 58 PPO updates = 61,440 env steps),
# from session 20's SFT checkpoint 500, against session 20's cloning-continued control
# (runs/l2s20/sft-s{0,1}, the same env steps). Same binary as session 20 (/tmp/askact-s20).
# Usage: arms.sh NAME SEED UPDATES [KEY=VALUE ...]; one run, in the foreground.
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
cd /work/main
C=runs/l2s20/sft/checkpoints/checkpoint-000500.safetensors
name=$1 seed=$2 updates=$3
shift 3
total=$(( 64000 + updates * 1024 ))
common=(--config /tmp/cfgs20/l2.toml --set learner.resume=$C --set train.total_steps=$total
  --set train.eval_episodes=500)
ppo=(--set learner.trainer.warm_start_updates=500 --set learner.trainer.ppo.action_logprob=action_sum
  --set learner.trainer.ppo.target_kl=0.02 --set learner.trainer.ppo.clip_vloss=false
  --set learner.trainer.ppo.ref_kl_coef=1 --set learner.trainer.ppo.learning_rate=2.5e-4
  --set learner.trainer.ppo.rollout_len=64 --set learner.trainer.ppo.num_minibatches=8
  --set learner.trainer.ppo.lr_warmup_updates=2 --set learner.trainer.value_warmup_updates=2
  --set learner.source.eval_every=12)
for kv in "$@"; do ppo+=(--set "$kv"); done
mkdir -p runs/l2s21
d=runs/l2s21/$name-s$seed
rm -rf $d
cmd=(/tmp/askact-s20 train "${common[@]}" --set run.dir=$d --set run.seed=$seed "${ppo[@]}")
echo "$(date -u +%FT%TZ) ${cmd[*]}" >> runs/l2s21/commands.txt
"${cmd[@]}" > $d.out 2>&1
echo "$(date -u +%FT%TZ) $d rc=$? $(grep -o 'fnv1a64:[0-9a-f]*' $d/logs/roles/broker.toml | head -1)" >> runs/l2s21/commands.txt
