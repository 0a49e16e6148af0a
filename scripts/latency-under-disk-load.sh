#!/usr/bin/env bash
# Round trips of a 6D session while the disk is busy: a fresh ergodicd (release) on a scratch
# state directory, `ergodic drive` for 20000 steps over publish/subscribe, and beside it
# 9 GB written with fsync (dd) and a snapshot asked for every 0.3 s. Prints the round trip's
# percentiles and how many exceeded 20 and 100 ms (a robot's command lives 100 ms).
# Usage: scripts/latency-under-disk-load.sh [ERGODICD] (default target/release/ergodicd).
set -euo pipefail
cd "$(dirname "$0")/.."
daemon=${1:-target/release/ergodicd}
scratch=$(mktemp -d "${TMPDIR:-/tmp}/ergodic-latency.XXXXXX")
port=$((20000 + RANDOM % 20000))
cat > "$scratch/ergodicd.toml" <<TOML
prefix = "ergodic"
state_dir = "$scratch/state"
log_level = "warn"
[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:$port"]
multicast_scouting = false
TOML
"$daemon" --config "$scratch/ergodicd.toml" > "$scratch/daemon.log" 2>&1 &
pid=$!
load=""
cleanup() {
    kill $load "$pid" 2>/dev/null || true
    wait 2>/dev/null || true
    rm -rf "$scratch"
}
trap cleanup EXIT
e="tcp/127.0.0.1:$port"
sleep 2
target/release/ergodic session --connect "$e" create lat examples/insertion-6d.toml > /dev/null
target/release/ergodic drive --connect "$e" --session lat --steps 500 --mode pubsub > /dev/null
(for _ in 1 2 3 4 5 6; do dd if=/dev/zero of="$scratch/big.bin" bs=1M count=1500 conv=fsync 2>/dev/null; done) &
load="$load $!"
(for _ in $(seq 1 40); do target/release/ergodic session --connect "$e" snapshot lat > /dev/null 2>&1; sleep 0.3; done) &
load="$load $!"
target/release/ergodic drive --connect "$e" --session lat --first-seq 500 --steps 20000 --mode pubsub \
    --out "$scratch/drive.csv" > /dev/null
python3 - "$scratch/drive.csv" <<'PY'
import csv, sys
rt = sorted(float(r["round_trip_us"]) for r in csv.DictReader(open(sys.argv[1])))
n = len(rt)
print(f"{n} round trips: p50 {rt[n // 2]:.0f} us, p99 {rt[int(n * 0.99)]:.0f} us, "
      f"max {rt[-1] / 1000:.1f} ms; over 20 ms: {sum(v > 20e3 for v in rt)}, "
      f"over 100 ms: {sum(v > 100e3 for v in rt)}")
PY
