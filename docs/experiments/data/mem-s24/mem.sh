#!/bin/bash
# Session 24: the learner's resident memory through checkpoint writes. Four updates of
# configs/l2.toml's PPO phase from an SFT checkpoint (so each checkpoint holds the model,
# Adam's moments and the reference policy), a checkpoint after every update, the learner
# process's VmRSS sampled every 0.2 s. Usage: mem.sh BINARY NAME (BINARY.commit names its
# commit); writes runs/mem24/NAME.rss (seconds since start, KiB) and NAME.out.
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
cd /work/main
bin=$1 name=$2
mkdir -p runs/mem24
d=runs/mem24/$name
rm -rf $d $d.rss
echo "$(date -u +%FT%TZ) binary from $(cat $bin.commit): $name" >> runs/mem24/commands.txt
$bin train --config configs/l2.toml --no-eval --set run.dir=$d \
  --set learner.resume=runs/l2s23/sftmb4-s0-sft500/checkpoint-000500.safetensors \
  --set train.total_steps=68096 --set learner.checkpoint_every=1 \
  --set learner.source.eval_every=0 > $d.out 2>&1 &
train=$!
t0=$(date +%s.%N)
while kill -0 $train 2>/dev/null; do
  p=$(pgrep -f "^$bin learner" | head -1)
  if [ -n "$p" ]; then
    kb=$(awk '/VmRSS/ {print $2}' /proc/$p/status 2>/dev/null)
    [ -n "$kb" ] && echo "$(echo "$(date +%s.%N) - $t0" | bc) $kb" >> $d.rss
  fi
  sleep 0.2
done
wait $train
echo "$(date -u +%FT%TZ) $name rc=$? max VmRSS $(sort -k2 -n $d.rss | tail -1 | awk '{print $2}') KiB" >> runs/mem24/commands.txt
