#!/usr/bin/env bash
# Fuzzes every reader of outside input for a bounded time (fuzz/: the protocol's decoder in both
# encodings, the ROS 2 face's CDR, the spec in TOML and JSON, the samples CSV, the daemon's log
# and session files, a standby's copy of a session),
# and exits non-zero if any target crashed, panicked, leaked past the memory limit or hung.
#
#   scripts/fuzz.sh            every target for FUZZ_SECONDS (default 30) each
#   FUZZ_SECONDS=300 scripts/fuzz.sh wal_records   only the targets named, for 300 s each
#
# A crash leaves its input in fuzz/artifacts/<target>/; replay it with
#   (cd fuzz && RUSTC_BOOTSTRAP=1 cargo fuzz run <target> artifacts/<target>/<file>)
# and make it a regression test beside the code that failed.
set -euo pipefail
cd "$(dirname "$0")/.."

seconds="${FUZZ_SECONDS:-30}"
# cargo-fuzz passes nightly-only flags (-Zsanitizer=address); this lets the stable toolchain
# take them. Only this script's cargo sees it.
export RUSTC_BOOTSTRAP=1
# The store targets write their input to files and read them back (fsyncs included): on tmpfs
# that costs no disk.
if [ -z "${TMPDIR:-}" ] && [ -d /dev/shm ] && [ -w /dev/shm ]; then
    export TMPDIR=/dev/shm
fi

if ! cargo fuzz --version >/dev/null 2>&1; then
    cargo install cargo-fuzz --locked --version 0.13.2
fi

python3 fuzz/seeds.py
cd fuzz
mapfile -t targets < <(if [ "$#" -gt 0 ]; then printf '%s\n' "$@"; else cargo fuzz list; fi)
cargo fuzz build

failed=()
mkdir -p logs
for t in "${targets[@]}"; do
    echo "== fuzz $t for ${seconds}s"
    # -timeout: an input taking 20 s is a hang (a finding); -rss_limit_mb: so is using 2 GiB
    # (and any single allocation over it). The corpus grows across runs on one machine.
    if cargo fuzz run "$t" "corpus/$t" -- \
        -max_total_time="$seconds" -timeout=20 -rss_limit_mb=2048 -print_final_stats=1 \
        >"logs/$t.log" 2>&1; then
        grep -E '^stat::number_of_executed_units|^stat::average_exec_per_sec|^stat::peak_rss_mb' \
            "logs/$t.log" | sed "s/^/   /"
    else
        echo "!! $t failed: fuzz/logs/$t.log" >&2
        grep -E 'ERROR|panicked|SUMMARY|Test unit written' "logs/$t.log" | head -20 >&2 || true
        failed+=("$t")
    fi
done

if [ "${#failed[@]}" -gt 0 ]; then
    echo "fuzz: ${#failed[@]} target(s) failed: ${failed[*]} (inputs in fuzz/artifacts/)" >&2
    exit 1
fi
echo "fuzz: ${#targets[@]} target(s), ${seconds}s each, no crash"
