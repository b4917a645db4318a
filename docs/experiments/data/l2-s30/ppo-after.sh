#!/bin/bash
# Session 30: once the SFT started by `RUNS=runs/l2s30 data/l2-s29/sft-ppo.sh BIN oldnum 0
# learner.trainer.policy.causal_kernel=false learner.trainer.ppo.bucket_min_fill=0
# learner.trainer.keep_denormals=true` has ended (its wrapper was stopped once the SFT had
# started, so its own PPO phase never ran), its checkpoint 500 goes, with this binary's
# default numerics, into the recipe's PPO phase (2 critic + 118 PPO updates,
# data/l2-s24/arm.sh) and into cloning continued at 1e-5 to the same 186,880 env steps
# (data/l2-s24/control.sh, 4 minibatches, as data/l2-s29/control-after.sh), side by side.
# Usage: ppo-after.sh BINARY SFT_PID SEED.
cd /work/main
bin=$1 pid=$2 seed=$3
export RUNS=runs/l2s30
while kill -0 $pid 2>/dev/null; do sleep 20; done
d=$RUNS/oldnum-sft-s0
echo "$(date -u +%FT%TZ) $d ended $(grep -o 'fnv1a64:[0-9a-f]*' $d/logs/roles/broker.toml | head -1)" >> $RUNS/commands.txt
ckpt=$d/checkpoints/checkpoint-000500.safetensors
[ -f $ckpt ] || { echo "no $ckpt" >> $RUNS/commands.txt; exit 1; }
bash docs/experiments/data/l2-s24/arm.sh $bin $RUNS/cfg/l2.toml oldsft-ppo $seed $ckpt train.total_steps=186880 &
sleep 30
bash docs/experiments/data/l2-s24/control.sh $bin $RUNS/cfg/l2.toml oldsft-ctrl $seed $ckpt \
  train.total_steps=186880 learner.trainer.ppo.num_minibatches=4 &
wait
