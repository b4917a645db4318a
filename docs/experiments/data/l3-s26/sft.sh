#!/bin/bash
# Session 26: rung 3's SFT (data/l3-s24/l3-cpu.toml's 500 cloning updates of 16 envs x 8 steps
# with 4 minibatches, i.e. train.total_steps=64000) with a 500-episode-per-split final eval,
# so PPO and the cloning-continued control can both resume from its update-500 checkpoint.
# Usage: sft.sh BINARY SEED; one run, in the foreground. BINARY.commit names its commit.
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
cd /work/main
bin=$1 seed=$2
runs=${RUNS:-runs/l3s26}
d=$runs/sft-s$seed
rm -rf $d
cmd=($bin train --config $runs/cfg/l3-cpu.toml --set run.dir=$d --set run.seed=$seed
  --set train.total_steps=64000 --set train.eval_episodes=500 --set learner.source.eval_every=100)
echo "$(date -u +%FT%TZ) binary from $(cat $bin.commit): ${cmd[*]}" >> $runs/commands.txt
"${cmd[@]}" > $d.out 2>&1
echo "$(date -u +%FT%TZ) $d rc=$? $(grep -o 'fnv1a64:[0-9a-f]*' $d/logs/roles/broker.toml | head -1)" >> $runs/commands.txt
