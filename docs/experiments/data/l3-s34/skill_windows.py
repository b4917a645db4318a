# Mean cloning NLL per label skill (bc_by_skill, mean per token) and the skills' shares,
# per 50 cloning updates, from run directories' tb/metrics.jsonl.
# python3 skill_windows.py RUN_DIR...
import json, sys

SKILLS = ["nav", "pick", "place", "open", "close", "ask", "stop"]
for path in sys.argv[1:]:
    w = {}
    for line in open(path + "/tb/metrics.jsonl"):
        d = json.loads(line)
        if "eval" in d or not isinstance(d.get("update"), dict):
            continue
        s = d["update"].get("bc_by_skill")
        if not s:
            continue
        k = (d["counters"]["update"] - 1) // 50
        acc = w.setdefault(k, [[0.0] * 7, [0] * 7, [0.0, 0]])
        for i in range(7):
            acc[0][i] += s["sum"][i]
            acc[1][i] += s["count"][i]
        acc[2][0] += d["update"]["bc_loss"]
        acc[2][1] += 1
    print(path)
    for k, (sums, counts, bc) in sorted(w.items()):
        total = sum(counts)
        cells = []
        for i, name in enumerate(SKILLS):
            if counts[i]:
                nll = sums[i] / counts[i]
                cells.append(f"{name} {nll:.3f} ({100 * counts[i] / total:.0f}%, {100 * sums[i] / sum(sums):.0f}% of loss)")
        print(f"  updates {50 * k + 1}-{50 * k + 50}: bc {bc[0] / bc[1]:.3f} | " + " | ".join(cells))
