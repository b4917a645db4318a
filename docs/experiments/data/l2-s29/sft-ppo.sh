#!/bin/bash
# Session 29: configs/l2.toml's recipe in two runs, so the SFT has its own 500-episode
# eval even if the PPO phase does not finish: 500 cloning updates (train.total_steps
# 64000), then data/l2-s24/arm.sh resumes checkpoint 500 into the PPO phase (2 critic + 118
# PPO updates, to 186,880 env steps). Overrides (e.g. sim.view.outcome_text=true) go to
# both. Usage: sft-ppo.sh BINARY NAME SEED [KEY=VALUE ...] (BINARY.commit names its
# commit); in the foreground. RUNS (default runs/l2s29) holds the runs and commands.txt.
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
cd /work/main
bin=$1 name=$2 seed=$3
shift 3
sets=()
for kv in "$@"; do sets+=(--set "$kv"); done
export RUNS=${RUNS:-runs/l2s29}
mkdir -p $RUNS/cfg
cp configs/default.toml configs/l2.toml $RUNS/cfg/
d=$RUNS/$name-sft-s$seed
rm -rf $d
cmd=($bin train --config $RUNS/cfg/l2.toml --set run.dir=$d --set run.seed=$seed
  --set train.total_steps=64000 --set train.eval_episodes=500 "${sets[@]}")
echo "$(date -u +%FT%TZ) binary from $(cat $bin.commit): ${cmd[*]}" >> $RUNS/commands.txt
"${cmd[@]}" > $d.out 2>&1
echo "$(date -u +%FT%TZ) $d rc=$? $(grep -o 'fnv1a64:[0-9a-f]*' $d/logs/roles/broker.toml | head -1)" >> $RUNS/commands.txt
ckpt=$d/checkpoints/checkpoint-000500.safetensors
[ -f $ckpt ] || { echo "no $ckpt" >> $RUNS/commands.txt; exit 1; }
bash docs/experiments/data/l2-s24/arm.sh $bin $RUNS/cfg/l2.toml $name-ppo $seed $ckpt "$@"
