#!/usr/bin/env bash
# Draws docs/crates.png, the workspace's crates and their normal dependencies (an arrow points
# from a crate to one it uses; the main outside crates are written in each box), from
# `cargo metadata`, so the picture in docs/ARCHITECTURE.md cannot drift from the Cargo.toml
# files. Needs Graphviz's `dot` (installed with apt-get when missing and run as root).
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v dot > /dev/null; then
    if [ "$(id -u)" = 0 ] && command -v apt-get > /dev/null; then
        apt-get install -y graphviz
    else
        echo "dot missing: apt-get install graphviz" >&2
        exit 1
    fi
fi
cargo metadata --format-version 1 --no-deps --offline | python3 -c '
import json, sys
meta = json.load(sys.stdin)
ours = {p["name"] for p in meta["packages"]}
# The outside crates that say what a crate is for, written in its box; the rest is noise.
shown = ["zenoh", "tokio", "rerun", "rapier3d-f64", "faer", "nalgebra"]
print("digraph crates {")
print("  rankdir=BT; nodesep=0.35; ranksep=0.45;")
print("  node [shape=box, style=\"rounded,filled\", fillcolor=\"#dbe9f6\", fontname=\"DejaVu Sans\", fontsize=11];")
print("  edge [color=\"#555555\", arrowsize=0.7];")
for p in sorted(meta["packages"], key=lambda p: p["name"]):
    name = p["name"]
    if name == "ergodic-e2e":
        continue  # tests only: it uses everything, as dev-dependencies
    normal = [d["name"] for d in p["dependencies"] if d["kind"] is None]
    bins = [t["name"] for t in p["targets"] if "bin" in t["kind"]]
    label = "<b>" + name + "</b>"
    if bins:
        label += "<br/>binary " + ", ".join(bins)
    optional = {d["name"] for d in p["dependencies"] if d["optional"]}
    outside = [d + (" (optional)" if d in optional else "") for d in shown if d in normal]
    if outside:
        label += "<br/><font color=\"#666666\" point-size=\"9\">" + ", ".join(outside) + "</font>"
    print(f"  \"{name}\" [label=<{label}>];")
    for dep in normal:
        if dep in ours:
            print(f"  \"{name}\" -> \"{dep}\";")
print("}")
' | dot -Tpng -Gdpi=110 -o docs/crates.png
echo "docs/crates.png"
