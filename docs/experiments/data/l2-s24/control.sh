#!/bin/bash
# Session 24: the cloning-continued control for an SFT checkpoint, as session 20's control
# ran: resume the checkpoint and keep cloning at 1e-5 (warm start never ends) to
# configs/l2.toml's 125,440 env steps, i.e. the same env steps as the recipe's PPO phase
# (480 cloning updates of 128 against 60 updates of 1,024).
# Usage: control.sh BINARY CONFIG NAME SEED CHECKPOINT [KEY=VALUE ...]; one run, in the
# foreground. BINARY.commit names the commit it was built from.
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
cd /work/main
bin=$1 cfg=$2 name=$3 seed=$4 ckpt=$5
shift 5
sets=()
for kv in "$@"; do sets+=(--set "$kv"); done
runs=${RUNS:-runs/l2s24}
mkdir -p $runs
d=$runs/$name-s$seed
rm -rf $d
cmd=($bin train --config $cfg --set learner.resume=$ckpt --set run.dir=$d
  --set run.seed=$seed --set train.eval_episodes=500
  --set learner.trainer.warm_start_updates=1000000000
  --set learner.trainer.warm_start_learning_rate=1e-5
  --set learner.trainer.warm_start_final_learning_rate=1e-5 --set learner.source.eval_every=96 "${sets[@]}")
echo "$(date -u +%FT%TZ) binary from $(cat $bin.commit): ${cmd[*]}" >> $runs/commands.txt
"${cmd[@]}" > $d.out 2>&1
echo "$(date -u +%FT%TZ) $d rc=$? $(grep -o 'fnv1a64:[0-9a-f]*' $d/logs/roles/broker.toml | head -1)" >> $runs/commands.txt
