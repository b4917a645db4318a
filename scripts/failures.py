#!/usr/bin/env python3
"""Failure breakdown of a learner evaluation.

Reads `eval/traces-UUUUUU.json` (written by `askact learner` at each evaluation and by
`--eval-checkpoint`) and sorts the failed episodes by the first step where the policy's
action differs from the explorer's, and by whether they end in a loop (the same action
again and again, or a short cycle). Usage:

    scripts/failures.py runs/small/eval/traces-000300.json [--show N]
    askact learner --config C --eval-checkpoint CKPT > eval.json; scripts/failures.py eval.json
"""
import argparse
import collections
import json


def verb(action):
    return action.split("(", 1)[0]


def classify(steps):
    for policy, expert in steps:
        if policy == expert:
            continue
        p, e = verb(policy), verb(expert)
        if p == "ask" and e == "ask":
            return "question names the wrong category"
        if e == "ask":
            return "does not ask when the expert would"
        if p == "ask":
            return "asks when the expert would not"
        if p == "pick" and e == "pick":
            return "picks the wrong object"
        if p == "pick":
            return "picks where it is not (expert moves)"
        if e == "pick":
            return "moves on when it could pick"
        if p == "nav" and e == "nav":
            return "searches in another order"
        if "place" in (p, e):
            return "place differs"
        return f"other ({p} vs {e})"
    return "follows the expert but fails (step limit)"


def ending(actions, window=10):
    """How a failed episode ends: "repeats one action" (an invalid action is a no-op, so
    the greedy policy sees the same state again), "cycles over P actions" (P = 2..4, e.g.
    nav between two receptacles), or "no cycle" over its last `window` actions."""
    tail = actions[-window:]
    for p in range(1, 5):
        if len(tail) >= 2 * p and all(tail[i] == tail[i + p] for i in range(len(tail) - p)):
            return "repeats one action" if p == 1 else f"cycles over {p} actions"
    return "no cycle"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("traces")
    ap.add_argument("--show", type=int, default=0, help="print N failed episodes per class")
    args = ap.parse_args()
    with open(args.traces) as f:
        episodes = json.load(f)
    if isinstance(episodes, dict):
        # The summary `--eval-checkpoint` prints holds the traces.
        episodes = episodes["traces"]
    by_class = collections.defaultdict(list)
    by_task = collections.Counter()
    endings = collections.Counter()
    solved = collections.Counter()
    for ep in episodes:
        by_task[ep["task_type"]] += 1
        if ep["success"]:
            solved[ep["task_type"]] += 1
        else:
            by_class[classify(ep["steps"])].append(ep)
            endings[ending([p for p, _ in ep["steps"]])] += 1
    total = len(episodes)
    ok = sum(solved.values())
    print(f"{ok}/{total} solved ({100.0 * ok / max(total, 1):.1f}%)")
    for task in sorted(by_task):
        print(f"  {task}: {solved[task]}/{by_task[task]}")
    print(f"{total - ok} failures, by first divergence from the explorer:")
    for name, eps in sorted(by_class.items(), key=lambda kv: -len(kv[1])):
        print(f"  {len(eps):4d}  {name}")
        for ep in eps[: args.show]:
            print(f"        {ep['instruction']}")
            for p, e in ep["steps"]:
                mark = " " if p == e else "*"
                print(f"          {mark} {p:32s} expert: {e}")
    print(f"{total - ok} failures, by how their last 10 actions end:")
    for name, n in endings.most_common():
        print(f"  {n:4d}  {name}")


if __name__ == "__main__":
    main()
