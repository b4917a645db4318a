#!/bin/bash
# PPO (1,024 env steps per update, KL to SFT) against cloning continued at
# 1e-5, the same 18,432 env steps, from one SFT checkpoint.
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
C=runs/l2s19/sft/checkpoints/checkpoint-000500.safetensors
# This binary ran train.total_steps / (env steps per update) updates in all, counted from 0
# (the launcher now bounds env steps instead: learner.total_env_steps).
common=(--config /tmp/cfgs19/l2.toml --set learner.resume=$C
  --set train.eval_episodes=500 --set sim.reward.invalid_penalty=0.5)
ppo=(--set train.total_steps=$(( (500 + 18) * 1024 )) --set learner.trainer.warm_start_updates=500 --set learner.trainer.ppo.action_logprob=action_sum
  --set learner.trainer.ppo.target_kl=0.02 --set learner.trainer.ppo.clip_vloss=false
  --set learner.trainer.ppo.ref_kl_coef=1 --set learner.trainer.ppo.learning_rate=2.5e-4
  --set learner.trainer.ppo.rollout_len=64 --set learner.trainer.ppo.num_minibatches=8
  --set learner.trainer.ppo.lr_warmup_updates=2 --set learner.trainer.value_warmup_updates=2
  --set learner.source.eval_every=6)
sft=(--set train.total_steps=$(( (500 + 144) * 128 )) --set learner.trainer.warm_start_updates=1000000000
  --set learner.trainer.warm_start_learning_rate=1e-5
  --set learner.trainer.warm_start_final_learning_rate=1e-5 --set learner.source.eval_every=48)
# Usage: arms.sh ARM SEED (ARM = ppo or sft); one run, in the foreground.
arm=$1 seed=$2
d=runs/l2s19/$arm-s$seed
rm -rf $d
case $arm in
  ppo) extra=("${ppo[@]}") ;;
  # ppo0: PPO without the no-op penalty (session 15's ppobig from this SFT).
  ppo0) extra=("${ppo[@]}" --set sim.reward.invalid_penalty=0) ;;
  # ppocrit: ppo0 with 6 critic updates (of 18) before PPO, for a better value function.
  ppocrit) extra=("${ppo[@]}" --set sim.reward.invalid_penalty=0 --set learner.trainer.value_warmup_updates=6) ;;
  *) extra=("${sft[@]}") ;;
esac
cmd=(/tmp/askact-s19 train "${common[@]}" --set run.dir=$d --set run.seed=$seed "${extra[@]}")
echo "$(date -u +%FT%TZ) ${cmd[*]}" >> runs/l2s19/commands.txt
"${cmd[@]}" > $d.out 2>&1
echo "$(date -u +%FT%TZ) $d rc=$? $(grep -o 'fnv1a64:[0-9a-f]*' $d/logs/roles/broker.toml | head -1)" >> runs/l2s19/commands.txt
