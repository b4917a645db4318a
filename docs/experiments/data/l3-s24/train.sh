#!/bin/bash
# Session 24: one `askact train` run of a config (with overrides) from scratch, with a chosen
# release binary (BINARY.commit names the commit it was built from); 500 held-out episodes
# per split at the end. The config is copied beside configs/*.toml first (`base` is
# relative to the file). Usage: train.sh BINARY CONFIG NAME SEED [KEY=VALUE ...]
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
cd /work/main
bin=$1 cfg=$2 name=$3 seed=$4
shift 4
sets=()
for kv in "$@"; do sets+=(--set "$kv"); done
mkdir -p runs/l3s24/cfg
cp configs/*.toml runs/l3s24/cfg/ && cp "$cfg" runs/l3s24/cfg/
d=runs/l3s24/$name-s$seed
rm -rf $d
cmd=($bin train --config runs/l3s24/cfg/$(basename "$cfg") --set run.dir=$d --set run.seed=$seed
  --set train.eval_episodes=500 "${sets[@]}")
echo "$(date -u +%FT%TZ) binary from $(cat $bin.commit): ${cmd[*]}" >> runs/l3s24/commands.txt
"${cmd[@]}" > $d.out 2>&1
echo "$(date -u +%FT%TZ) $d rc=$? $(grep -o 'fnv1a64:[0-9a-f]*' $d/logs/roles/broker.toml | head -1)" >> runs/l3s24/commands.txt
