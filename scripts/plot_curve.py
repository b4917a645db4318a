#!/usr/bin/env python3
"""Held-out success curves of learner runs, as one SVG (no dependencies).

Reads the `{"eval": ..}` lines of each run's `tb/metrics.jsonl`. Usage:

    scripts/plot_curve.py out.svg runs/a:"label a" runs/b:"label b" [--goal 0.8]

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


def curve(run_dirs):
    points = [(d["update"], d["eval"]["success_rate"]) for d in lines(run_dirs) if "eval" in d]
    return sorted(dict(points).items())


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
    args = ap.parse_args()
    curves = []
    for spec in args.runs:
        path, _, label = spec.partition(":")
        name = os.path.basename(path.split("+")[-1].rstrip("/"))
        curves.append((label or name, curve(path)))
    x_max = max((u for _, pts in curves for u, _ in pts), default=1)
    step = 50 if x_max > 200 else 25
    x_max = -(-x_max // step) * step
    x = lambda u: LEFT + (RIGHT - LEFT) * u / x_max
    y = lambda r: BOTTOM - (BOTTOM - TOP) * r
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" '
        'font-family="sans-serif" font-size="12">',
        f'<rect width="{W}" height="{H}" fill="white"/>',
        f'<text x="{LEFT}" y="18">{args.title}</text>',
    ]
    shades = {"clone": "#eef3fb", "critic": "#fdf3e6", "ppo": "#eefaf0"}
    for start, end, phase in phases(args.runs[0].partition(":")[0]):
        x0, x1 = x(max(start, 0)), x(min(end, x_max))
        out.append(f'<rect x="{x0:.1f}" y="{TOP}" width="{max(x1 - x0, 1):.1f}" '
                   f'height="{BOTTOM - TOP}" fill="{shades.get(phase, "#f4f4f4")}"/>'
                   f'<text x="{(x0 + x1) / 2:.1f}" y="{TOP + 14}" text-anchor="middle" '
                   f'fill="#666">{phase}</text>')
    for i in range(6):
        r = i / 5
        out.append(f'<line x1="{LEFT}" x2="{RIGHT}" y1="{y(r):.1f}" y2="{y(r):.1f}" stroke="#ddd"/>'
                   f'<text x="{LEFT - 8}" y="{y(r) + 4:.1f}" text-anchor="end">{round(100 * r)}%</text>')
    for u in range(0, x_max + 1, step):
        out.append(f'<text x="{x(u):.1f}" y="{BOTTOM + 16}" text-anchor="middle">{u}</text>')
    out.append(f'<text x="{(LEFT + RIGHT) / 2}" y="{H - 8}" text-anchor="middle">update</text>')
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
        ly = BOTTOM - 12 - 16 * (len(curves) - 1 - i)
        out.append(f'<line x1="{RIGHT - 200}" x2="{RIGHT - 180}" y1="{ly}" y2="{ly}" '
                   f'stroke="{c}" stroke-width="2"/>'
                   f'<text x="{RIGHT - 174}" y="{ly + 4}">{label}</text>')
    out.append("</svg>")
    with open(args.out, "w") as f:
        f.write("\n".join(out) + "\n")


if __name__ == "__main__":
    main()
