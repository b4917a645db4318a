#!/bin/bash
# Session 21: session 20's cloning-continued control (runs/l2s20/sft-s$SEED, 480 updates at
# 1e-5 from SFT checkpoint 500) run on to TOTAL env steps with `askact train --resume`
# (cloning keeps Adam's moments across a resume, so this is the same run made longer).
# The old binary counts episodes from 0 again on resume, so the episode logs are copied
# aside first. Usage: extend-sft.sh SEED TOTAL
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
cd /work/main
seed=$1 total=$2
d=runs/l2s20/sft-s$seed
cp -r $d/episodes $d/episodes.before-resume-$total
cp $d/eval/final.json $d/eval/final-before-resume-$total.json
cmd=(/tmp/askact-s20 train --resume $d --set train.total_steps=$total)
echo "$(date -u +%FT%TZ) ${cmd[*]}" >> runs/l2s21/commands.txt
"${cmd[@]}" > $d-resume-$total.out 2>&1
echo "$(date -u +%FT%TZ) $d resumed to $total rc=$?" >> runs/l2s21/commands.txt
