#!/bin/bash
# Session 26: rung 3's SFT cloned on from its update-500 checkpoint (sft.sh's run) to update
# 1,000 (train.total_steps=128000), same rate and minibatches, held-out eval every 100
# updates and 500 episodes per split at the end. Resumable: a stopped run keeps a
# checkpoint every 25 updates (askact train --resume DIR).
# Usage: sft-more.sh BINARY SEED; one run, in the foreground. BINARY.commit names its commit.
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
cd /work/main
bin=$1 seed=$2
runs=${RUNS:-runs/l3s26}
d=$runs/sft1000-s$seed
rm -rf $d
cmd=($bin train --config $runs/cfg/l3-cpu.toml
  --set learner.resume=$runs/sft-s$seed/checkpoints/checkpoint-000500.safetensors
  --set run.dir=$d --set run.seed=$seed --set train.total_steps=128000
  --set learner.trainer.warm_start_updates=1000 --set train.eval_episodes=500
  --set learner.source.eval_every=100)
echo "$(date -u +%FT%TZ) binary from $(cat $bin.commit): ${cmd[*]}" >> $runs/commands.txt
"${cmd[@]}" > $d.out 2>&1
echo "$(date -u +%FT%TZ) $d rc=$? $(grep -o 'fnv1a64:[0-9a-f]*' $d/logs/roles/broker.toml | head -1)" >> $runs/commands.txt
