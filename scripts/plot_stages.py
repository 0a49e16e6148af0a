#!/usr/bin/env python3
"""Plots the daemon's own stages of `ergodic bench roundtrip --stages --out F.csv` runs as
stacked bars of their medians, one bar per run, for docs/BENCHMARKS.md.

    python3 -m pip install -r scripts/plot-requirements.txt
    python3 scripts/plot_stages.py OUT.png "LABEL=a.csv" ["LABEL=b.csv" ...]

Each bar stacks the p50 of every stage but the engine's ("round trips stage <name>" rows of
the CSV: the benchmark's paced round trips, both patterns); a dot marks the run's `own` p50,
which is the median of the per-step sums and so need not equal the sum of the medians.
Nothing is smoothed or fitted.
"""
import csv
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

STAGES = ["ingress", "queue", "check", "log_record", "encode", "log_wait", "send"]


def read_run(path):
    """The p50 of each stage of the paced round trips, and of `own`."""
    p50 = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            what = row["what"]
            if what.startswith("round trips stage "):
                p50[what.removeprefix("round trips stage ")] = float(row["p50_us"])
    missing = [s for s in STAGES + ["own"] if s not in p50]
    if missing:
        sys.exit(f"{path}: no stage rows for {', '.join(missing)} (run the bench with --stages)")
    return p50


def main(argv):
    if len(argv) < 3:
        sys.exit(__doc__)
    out, runs = argv[1], []
    for arg in argv[2:]:
        label, sep, path = arg.partition("=")
        if not sep or not path:
            sys.exit(f"expected LABEL=FILE.csv, got {arg!r}")
        runs.append((label, read_run(path)))
    fig, ax = plt.subplots(figsize=(9, 4.5))
    x = range(len(runs))
    bottom = [0.0] * len(runs)
    for stage in STAGES:
        h = [p50[stage] for _, p50 in runs]
        ax.bar(x, h, bottom=bottom, label=stage)
        bottom = [b + v for b, v in zip(bottom, h)]
    ax.plot(x, [p50["own"] for _, p50 in runs], "ko", label="own (p50 of the sums)")
    ax.axhline(30, color="grey", linestyle="--", linewidth=0.8, label="target (30 us)")
    ax.set_xticks(list(x), [label for label, _ in runs])
    ax.set_ylabel("median per step, us")
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=100)


if __name__ == "__main__":
    main(sys.argv)
