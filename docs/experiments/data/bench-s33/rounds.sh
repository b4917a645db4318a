#!/bin/bash
# Session 33: askact bench e2e with five rounds (replay, pipeline, replay, ... ), synchronous
# and overlapped, on the quiet machine. Usage: rounds.sh BINARY [SUFFIX] (SUFFIX names the
# output folders: sync$SUFFIX, overlap$SUFFIX)
export XDG_RUNTIME_DIR=/tmp/askact-xdg-0
cd /work/main
bin=$1 sfx=$2 out=docs/experiments/data/bench-s33
$bin bench e2e --e2e-updates 12 --e2e-rounds 5 --out /tmp/bench-s33/sync$sfx > /tmp/bench-s33-sync$sfx.log 2>&1
mkdir -p $out/sync$sfx && cp /tmp/bench-s33/sync$sfx/bench-e2e.{md,json} $out/sync$sfx/
$bin bench e2e --e2e-updates 12 --e2e-rounds 5 --set learner.trainer.overlap_collection=true --out /tmp/bench-s33/overlap$sfx > /tmp/bench-s33-overlap$sfx.log 2>&1
mkdir -p $out/overlap$sfx && cp /tmp/bench-s33/overlap$sfx/bench-e2e.{md,json} $out/overlap$sfx/
