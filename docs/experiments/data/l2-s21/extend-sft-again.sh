#!/bin/bash
# Session 22: second resume of runs/l2s20/sft-s1 to 186880 (the first was killed at checkpoint 1050).
export OMP_NUM_THREADS=1 XDG_RUNTIME_DIR=/tmp/askact-xdg-0
cd /work/main
d=runs/l2s20/sft-s1; total=186880
cp -r $d/episodes $d/episodes.before-second-resume-$total
cmd=(/tmp/askact-s20 train --resume $d --set train.total_steps=$total)
echo "$(date -u +%FT%TZ) ${cmd[*]}" >> runs/l2s21/commands.txt
"${cmd[@]}" > $d-resume2-$total.out 2>&1
echo "$(date -u +%FT%TZ) $d resumed to $total rc=$?" >> runs/l2s21/commands.txt
