#!/usr/bin/env python3
"""The in-training held-out curve of a run (eval/traces-UPDATE.json: 50 unseen-scenes
episodes every eval_every updates), in the schema of data/l2-s27/search-sft-heldout.json,
and its successes per window of cloning updates beside that file's `sftmb4_s0`.
Usage: heldout_curve.py RUN_DIR NAME OUT.json"""
import glob
import json
import os
import sys

run, name, out = sys.argv[1:4]
curve = []
for path in sorted(glob.glob(os.path.join(run, "eval", "traces-*.json"))):
    update = int(os.path.basename(path)[7:-5])
    eps = json.load(open(path))
    by = {}
    for e in eps:
        n, s = by.get(e["task_type"], (0, 0))
        by[e["task_type"]] = (n + 1, s + int(e["success"]))
    curve.append({"update": update, "successes": sum(int(e["success"]) for e in eps),
                  "episodes": len(eps), "by_task": [[t, n, s] for t, (n, s) in by.items()]})
json.dump({name: curve}, open(out, "w"))
ref = json.load(open(os.path.join(os.path.dirname(__file__), "..", "l2-s27",
                                  "search-sft-heldout.json")))["sftmb4_s0"]
for lo, hi in [(1, 150), (151, 300), (301, 450), (451, 500)]:
    def window(c):
        pts = [p for p in c if lo <= p["update"] <= hi]
        s, n = sum(p["successes"] for p in pts), sum(p["episodes"] for p in pts)
        na = sum(s for p in pts for t, _, s in p["by_task"] if t == "no_ambiguity")
        return f"{100 * s / max(n, 1):.1f}% ({s}/{n}), no-ambiguity {na}"
    print(f"updates {lo}-{hi}: {name} {window(curve)} | sftmb4 {window(ref)}")
