#!/usr/bin/env python3
"""Plots a `ergodic bench peers --out F.csv` run as bars of each controller's median step per
case, on a log scale, for docs/BENCHMARKS.md.

    python3 -m pip install -r scripts/plot-requirements.txt
    python3 scripts/plot_peers.py docs/bench-peers.csv OUT.png

A bar is a median; the tick above it is the 99th percentile. The dashed line over each case
is the issue's target for the TT step: ttpy's median over 100 in 6D, over 50 in 15D (over
50 wherever d is not 6). Nothing is smoothed or fitted.
"""
import csv
import sys
from collections import OrderedDict

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

CONTROLLERS = [
    ("ttpy", "ttpy (the authors' library)", "#999999"),
    ("dense", "dense (Rust)", "#cccccc"),
    ("tt-reference", "TT, reference update", "#9ecae1"),
    ("tt-fast", "TT, fast update", "#3182bd"),
    ("tt-splitting", "TT, splitting update", "#08519c"),
    ("tt-batched", "TT, batched update (default)", "#08306b"),
]


def read(path):
    """case -> (dims, {controller: (median_s, p99_s)}), in the file's order."""
    cases = OrderedDict()
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            dims, got = cases.setdefault(row["case"], (int(row["dims"]), {}))
            got[row["controller"]] = (float(row["median_s"]), float(row["p99_s"]))
    return cases


def main():
    if len(sys.argv) != 3:
        sys.exit("usage: plot_peers.py BENCH_PEERS.csv OUT.png")
    cases = read(sys.argv[1])
    if not cases:
        sys.exit(f"{sys.argv[1]}: no rows")
    width = 0.8 / len(CONTROLLERS)
    fig, ax = plt.subplots(figsize=(9, 5.2))
    for i, (key, label, color) in enumerate(CONTROLLERS):
        xs, med, p99 = [], [], []
        for c, (_, got) in enumerate(cases.values()):
            if key in got:
                xs.append(c + (i - (len(CONTROLLERS) - 1) / 2) * width)
                med.append(got[key][0] * 1e6)
                p99.append(got[key][1] * 1e6)
        ax.bar(xs, med, width, label=label, color=color)
        ax.scatter(xs, p99, marker="_", color="black", s=40, zorder=3)
    for c, (dims, got) in enumerate(cases.values()):
        if "ttpy" in got:
            ratio = 100 if dims == 6 else 50
            target = got["ttpy"][0] * 1e6 / ratio
            ax.hlines(target, c - 0.45, c + 0.45, colors="red", linestyles="dashed")
            ax.annotate(f"target: ttpy / {ratio}", (c, target), xytext=(0, -10),
                        textcoords="offset points", fontsize=7, color="red", ha="center")
    ax.set_yscale("log")
    ax.set_xticks(range(len(cases)))
    ax.set_xticklabels(list(cases))
    ax.set_ylabel("step, us (bar: median; tick: p99)")
    ax.set_title("ergodic bench peers: one control step per case")
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=3, frameon=False)
    fig.tight_layout()
    fig.savefig(sys.argv[2], dpi=110)


if __name__ == "__main__":
    main()
