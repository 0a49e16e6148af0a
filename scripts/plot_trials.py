#!/usr/bin/env python3
"""Plots how many trials of `sim-bridge trials --out` CSVs had inserted by each simulated time,
one curve per run, for docs/PEG_IN_HOLE.md.

    python3 -m pip install -r scripts/plot-requirements.txt
    python3 scripts/plot_trials.py OUT.png "LABEL=a.csv,b.csv,..." ["LABEL=..." ...]

Each argument after the PNG is a run: a label, then the CSVs of its seeds (comma-separated).
A curve is the share of the run's trials whose `success` is true with `time_s` at or below t,
so it ends at the run's success rate at the trial's time limit (the largest time seen, or 40 s).
Nothing is smoothed or fitted.
"""
import csv
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def read_run(paths):
    """The insertion times of the successes and the number of trials."""
    times, n = [], 0
    for path in paths:
        with open(path, newline="") as f:
            for row in csv.DictReader(f):
                n += 1
                if row["success"] == "true":
                    times.append(float(row["time_s"]))
    if n == 0:
        sys.exit(f"no trials in {paths}")
    return sorted(times), n


def main(argv):
    if len(argv) < 3:
        sys.exit(__doc__)
    out, runs = argv[1], []
    for arg in argv[2:]:
        label, sep, files = arg.partition("=")
        if not sep or not files:
            sys.exit(f"expected LABEL=a.csv,b.csv, got {arg!r}")
        runs.append((label, *read_run(files.split(","))))
    limit = max([40.0] + [t for _, ts, _ in runs for t in ts])
    fig, ax = plt.subplots(figsize=(7.5, 4.5), dpi=120)
    for label, times, n in runs:
        xs = [0.0] + [t for t in times for _ in (0, 1)] + [limit]
        ys = [0.0] + [v for i in range(len(times)) for v in (i / n, (i + 1) / n)] + [len(times) / n]
        ax.plot(xs, [100 * y for y in ys], label=f"{label}: {len(times)}/{n}")
    ax.axhline(90, color="grey", linewidth=0.8, linestyle="--")
    ax.set_xlim(0, limit)
    ax.set_ylim(0, 100)
    ax.set_xlabel("simulated time, s")
    ax.set_ylabel("trials inserted, %")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out)


if __name__ == "__main__":
    main(sys.argv)
