#!/bin/bash
# Session 31: an arm of session 30 run on from its final checkpoint (same binary, config
# and KL reference, which the checkpoint keeps) to train.total_steps=309760, i.e. 120
# more updates of 1,024 steps for PPO, 960 more of 128 for the cloning control. Episodes
# come from run.seed $SEED (default 100), not the first run's seed, so the second half sees new ones.
# Usage: continue.sh BINARY NAME CHECKPOINT ppo|control; one run, in the foreground.
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
cd /work/main
bin=$1 name=$2 ckpt=$3 kind=$4
runs=runs/l2s31
mkdir -p $runs
d=$runs/$name
rm -rf $d
cmd=($bin train --config runs/l2s30/cfg/l2.toml --set learner.resume=$ckpt --set run.dir=$d
  --set run.seed=${SEED:-100} --set train.eval_episodes=500 --set train.total_steps=309760)
if [ "$kind" = control ]; then
  cmd+=(--set learner.trainer.warm_start_updates=1000000000
    --set learner.trainer.warm_start_learning_rate=1e-5
    --set learner.trainer.warm_start_final_learning_rate=1e-5
    --set learner.source.eval_every=96 --set learner.trainer.ppo.num_minibatches=4)
fi
echo "$(date -u +%FT%TZ) binary from $(cat $bin.commit): ${cmd[*]}" >> $runs/commands.txt
"${cmd[@]}" > $d.out 2>&1
echo "$(date -u +%FT%TZ) $d rc=$? $(grep -o 'fnv1a64:[0-9a-f]*' $d/logs/roles/broker.toml | head -1)" >> $runs/commands.txt
