#!/usr/bin/env python3
"""Held-out success curves of learner runs, as one SVG (no dependencies).

Reads the `{"eval": ..}` lines of each run's `tb/metrics.jsonl`. Usage:

    scripts/plot_curve.py out.svg runs/a:"label a" runs/b:"label b" [--goal 0.8]
    scripts/plot_curve.py out.svg runs/a runs/b --metric rollout --x steps --smooth 10

`runs/sft+runs/ppo:label` joins a run and the runs resumed from its checkpoint into one
curve (later runs win at the same update). The first curve's training phases (the `phase` of its update lines: clone, critic,
ppo) are drawn as shaded bands behind the curves.
"""
import argparse
import json
import os

COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b"]
W, H, LEFT, RIGHT, TOP, BOTTOM = 640, 360, 60, 620, 30, 310


def lines(run_dirs):
    """The metrics lines of `a+b+...`, in that order."""
    for run_dir in run_dirs.split("+"):
        with open(os.path.join(run_dir, "tb", "metrics.jsonl")) as f:
            for line in f:
                yield json.loads(line)


def curve(run_dirs, metric="eval", x_axis="update", smooth=1):
    """[(x, success)]: held-out evals, or the sampled rollouts' success of each update
    (a trailing mean over `smooth` updates); x is the update or env steps in thousands."""
    def at(d):
        if x_axis == "update":
            return d["update"] if "eval" in d else d["counters"]["update"]
        return (d["global_step"] if "eval" in d else d["counters"]["global_step"]) / 1000
    if metric == "eval":
        points = [(at(d), d["eval"]["success_rate"]) for d in lines(run_dirs) if "eval" in d]
        return sorted(dict(points).items())
    raw = sorted(dict((at(d), d["rollout"]["successes"] / max(d["rollout"]["episodes"], 1))
                      for d in lines(run_dirs) if "rollout" in d).items())
    return [(u, sum(r for _, r in raw[max(0, i + 1 - smooth):i + 1]) / len(raw[max(0, i + 1 - smooth):i + 1]))
            for i, (u, _) in enumerate(raw)]


def phases(run_dirs):
    """[(first update, last update, phase)] of the runs' update lines."""
    spans = []
    for d in lines(run_dirs):
        phase = d.get("phase")
        if phase is None or "counters" not in d:
            continue
        u = d["counters"]["update"]
        if spans and spans[-1][2] == phase:
            spans[-1][1] = u
        else:
            spans.append([u - 1, u, phase])
    return spans


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("runs", nargs="+", help="RUN_DIR or RUN_DIR:label")
    ap.add_argument("--goal", type=float, default=None)
    ap.add_argument("--title", default="held-out success (unseen_scenes, greedy)")
    ap.add_argument("--metric", choices=["eval", "rollout"], default="eval",
                    help="held-out evals, or the sampled rollouts' success per update")
    ap.add_argument("--x", choices=["update", "steps"], default="update", dest="x_axis")
    ap.add_argument("--smooth", type=int, default=1, help="trailing mean over N updates (rollout)")
    ap.add_argument("--no-phases", action="store_true", help="no phase bands")
    ap.add_argument("--legend", choices=["bottom", "top"], default="bottom")
    args = ap.parse_args()
    curves = []
    for spec in args.runs:
        path, _, label = spec.partition(":")
        name = os.path.basename(path.split("+")[-1].rstrip("/"))
        curves.append((label or name, curve(path, args.metric, args.x_axis, max(args.smooth, 1))))
    x_max = max((u for _, pts in curves for u, _ in pts), default=1)
    x_min = min((u for _, pts in curves for u, _ in pts), default=0)
    span = x_max - x_min
    step = 50 if span > 200 else 25 if span > 60 else 10 if span > 25 else 5
    x_min = x_min // step * step
    x_max = -(-x_max // step) * step
    x = lambda u: LEFT + (RIGHT - LEFT) * (u - x_min) / max(x_max - x_min, 1)
    y = lambda r: BOTTOM - (BOTTOM - TOP) * r
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" '
        'font-family="sans-serif" font-size="12">',
        f'<rect width="{W}" height="{H}" fill="white"/>',
        f'<text x="{LEFT}" y="18">{args.title}</text>',
    ]
    shades = {"clone": "#eef3fb", "critic": "#fdf3e6", "ppo": "#eefaf0"}
    bands = [] if args.no_phases or args.x_axis != "update" else phases(args.runs[0].partition(":")[0])
    for start, end, phase in bands:
        x0, x1 = x(max(start, x_min)), x(min(end, x_max))
        out.append(f'<rect x="{x0:.1f}" y="{TOP}" width="{max(x1 - x0, 1):.1f}" '
                   f'height="{BOTTOM - TOP}" fill="{shades.get(phase, "#f4f4f4")}"/>'
                   f'<text x="{(x0 + x1) / 2:.1f}" y="{TOP + 14}" text-anchor="middle" '
                   f'fill="#666">{phase}</text>')
    for i in range(6):
        r = i / 5
        out.append(f'<line x1="{LEFT}" x2="{RIGHT}" y1="{y(r):.1f}" y2="{y(r):.1f}" stroke="#ddd"/>'
                   f'<text x="{LEFT - 8}" y="{y(r) + 4:.1f}" text-anchor="end">{round(100 * r)}%</text>')
    for u in range(int(x_min), int(x_max) + 1, step):
        out.append(f'<text x="{x(u):.1f}" y="{BOTTOM + 16}" text-anchor="middle">{u}</text>')
    x_label = "update" if args.x_axis == "update" else "env steps (thousands)"
    out.append(f'<text x="{(LEFT + RIGHT) / 2}" y="{H - 8}" text-anchor="middle">{x_label}</text>')
    if args.goal is not None:
        out.append(f'<line x1="{LEFT}" x2="{RIGHT}" y1="{y(args.goal):.1f}" y2="{y(args.goal):.1f}" '
                   'stroke="#c33" stroke-dasharray="4 3"/>'
                   f'<text x="{RIGHT}" y="{y(args.goal) - 5:.1f}" text-anchor="end" fill="#c33">goal</text>')
    for i, (label, pts) in enumerate(curves):
        c = COLOURS[i % len(COLOURS)]
        path = " ".join(f"{x(u):.1f},{y(r):.1f}" for u, r in pts)
        out.append(f'<polyline fill="none" stroke="{c}" stroke-width="2" points="{path}"/>')
        for u, r in pts:
            out.append(f'<circle cx="{x(u):.1f}" cy="{y(r):.1f}" r="2.5" fill="{c}"/>')
        # Legend in the lower right, where early low points rarely reach.
        ly = BOTTOM - 12 - 16 * (len(curves) - 1 - i) if args.legend == "bottom" else TOP + 28 + 16 * i
        out.append(f'<line x1="{RIGHT - 200}" x2="{RIGHT - 180}" y1="{ly}" y2="{ly}" '
                   f'stroke="{c}" stroke-width="2"/>'
                   f'<text x="{RIGHT - 174}" y="{ly + 4}">{label}</text>')
    out.append("</svg>")
    with open(args.out, "w") as f:
        f.write("\n".join(out) + "\n")


if __name__ == "__main__":
    main()
