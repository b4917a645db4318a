#!/usr/bin/env bash
# PPO against SFT continued for the same env steps, from one SFT checkpoint, on the real
# pipeline (`askact train`: actor processes, broker, learner). Each arm resumes the
# checkpoint in its own run directory and ends with the final table on EPISODES held-out
# episodes per split (eval/final.json), one run per seed. Runs one arm at a time.
#
#   scripts/ppo_vs_sft.sh CONFIG CHECKPOINT UPDATES OUT_DIR "SEEDS" ARM...
#
# An ARM is NAME or NAME:key=value,key=value (extra --set overrides). Built-in names:
#   sft      cloning goes on at the PPO learning rate (the SFT-continued control)
#   ppo      the config's own critic warm-up and PPO phases
# Every command and the run's config hash go to OUT_DIR/commands.txt.
set -euo pipefail
config=$1 checkpoint=$2 updates=$3 out=$4 seeds=$5
shift 5
askact=${ASKACT:-target/debug/askact}
episodes=${EPISODES:-500}
# Env steps per update: actors x n_envs x rollout_len (2 x 8 x 8 in configs/default.toml),
# of the arms and of the run that wrote the checkpoint.
per_update=${STEPS_PER_UPDATE:-128}
ckpt_per_update=${CHECKPOINT_STEPS_PER_UPDATE:-128}
mkdir -p "$out"
# The checkpoint's update count is in its name (checkpoint-000175.safetensors).
base=$(basename "$checkpoint" .safetensors)
start=$((10#${base#checkpoint-}))
for arm in "$@"; do
  name=${arm%%:*}
  extra=()
  if [[ $arm == *:* ]]; then
    IFS=',' read -r -a sets <<< "${arm#*:}"
    for kv in "${sets[@]}"; do extra+=(--set "$kv"); done
  fi
  case $name in
    sft*) phase=(--set learner.trainer.warm_start_updates=1000000000
                 --set "learner.trainer.warm_start_learning_rate=${SFT_LR:-2.5e-5}"
                 --set "learner.trainer.warm_start_final_learning_rate=${SFT_LR:-2.5e-5}") ;;
    *) phase=() ;;
  esac
  for seed in $seeds; do
    dir=$out/$name-s$seed
    # train.total_steps counts env steps from the first update, across the resume.
    total=$(( start * ckpt_per_update + updates * per_update ))
    cmd=("$askact" train --config "$config" --set "run.dir=$dir" --set "run.seed=$seed"
         --set "learner.resume=$checkpoint" --set "train.total_steps=$total"
         --set "train.eval_episodes=$episodes" "${phase[@]}" "${extra[@]}")
    echo "$(date -u +%FT%TZ) ${cmd[*]}" >> "$out/commands.txt"
    "${cmd[@]}" > "$dir.out" 2>&1 || echo "$(date -u +%FT%TZ) FAILED $dir" >> "$out/commands.txt"
    hash=$(grep -o 'fnv1a64:[0-9a-f]*' "$dir/logs/roles/broker.toml" 2>/dev/null | head -1 || true)
    echo "  -> $dir config_hash=$hash" >> "$out/commands.txt"
  done
done
