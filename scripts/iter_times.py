#!/usr/bin/env python3
"""Per-update seconds of a run (tb/metrics.jsonl): rollout inference, update forward and
backward, SPS; then the means over the PPO updates. Usage: iter_times.py RUN_DIR..."""
import json
import sys


def rows(run):
    for line in open(f"{run}/tb/metrics.jsonl"):
        d = json.loads(line)
        if "iteration_s" not in d:
            continue
        r, u = d["rollout"]["perf"], (d.get("update") or {}).get("perf") or {}
        yield d["counters"]["update"], d["phase"], d["iteration_s"], r.get("act_s", 0.0), \
            u.get("forward_s", 0.0), u.get("backward_s", 0.0), d["rollout"]["steps"]


for run in sys.argv[1:]:
    ppo = [r for r in rows(run) if r[1] == "ppo"]
    if not ppo:
        print(f"{run}: no PPO updates")
        continue
    n = len(ppo)
    mean = lambda i: sum(r[i] for r in ppo) / n
    steps = sum(r[6] for r in ppo)
    secs = sum(r[2] for r in ppo)
    print(f"{run}: {n} PPO updates, {mean(2):.2f} s each (act {mean(3):.2f}, forward "
          f"{mean(4):.2f}, backward {mean(5):.2f}), {steps / secs:.1f} env steps/s")
