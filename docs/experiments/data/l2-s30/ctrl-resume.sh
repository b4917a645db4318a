#!/bin/bash
# Session 30: the control (oldsft-ctrl-s0, started by ppo-after.sh) was stopped with SIGINT at
# update ~620 to free a core for the k2 arm; once the k3 PPO arm has ended, resume it to its
# 186,880 env steps with the binary that started it. A resume draws new episode seeds from
# the checkpoint's update. Usage: ctrl-resume.sh BINARY WAIT_PID.
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
cd /work/main
bin=$1 pid=$2
runs=runs/l2s30
while kill -0 $pid 2>/dev/null; do sleep 15; done
d=$runs/oldsft-ctrl-s0
echo "$(date -u +%FT%TZ) binary from $(cat $bin.commit): $bin train --resume $d" >> $runs/commands.txt
$bin train --resume $d >> $d.out 2>&1
echo "$(date -u +%FT%TZ) $d rc=$? $(grep -o 'fnv1a64:[0-9a-f]*' $d/logs/roles/broker.toml | head -1)" >> $runs/commands.txt
