#!/usr/bin/env python3
"""A run's PPO phase from tb/metrics.jsonl, per ten updates: sampled rollout success, the k3
KL to the reference, the largest gradient norm (before clipping) and the in-training held-out
evaluations (50 unseen-scenes episodes). Usage: rollout_tens.py RUN_DIR"""
import json
import os
import sys

rows, evals = [], []
for line in open(os.path.join(sys.argv[1], "tb", "metrics.jsonl")):
    d = json.loads(line)
    if "eval" in d:
        evals.append((d["update"], d["eval"]["success_rate"]))
    if d.get("phase") == "ppo":
        r, u = d["rollout"], d["update"]
        rows.append((r["successes"], r["episodes"], u["ref_kl"], u["grad_norm"]))
for i in range(0, len(rows), 10):
    chunk = rows[i:i + 10]
    s, n = sum(c[0] for c in chunk), sum(c[1] for c in chunk)
    kl = sum(c[2] for c in chunk) / len(chunk)
    gn = max(c[3] for c in chunk)
    print(f"PPO updates {i + 1}-{i + len(chunk)}: rollout success {s / n:.3f} ({s}/{n}), "
          f"ref KL {kl:.2f}, max grad norm {gn:.1f}")
print("held-out (update, success):", ", ".join(f"{u} {sr:.2f}" for u, sr in evals))
