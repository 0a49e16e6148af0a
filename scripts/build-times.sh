#!/usr/bin/env bash
# Measures what the README's first section reports: from a fresh clone of HEAD with empty
# target directories, the wall time of compiling the tests, of running them, the size of
# the target directory they leave, and of the release build of the daemon without Rerun.
# Run it on an otherwise idle machine: every figure is wall-clock time.
#   scripts/build-times.sh [--release-workspace]   (also times `cargo build --release --workspace`)
set -euo pipefail
cd "$(dirname "$0")/.."
work=$(mktemp -d "${TMPDIR:-/tmp}/build-times.XXXXXX")
# KEEP=1 leaves the clone and its targets for a look afterwards.
[ -n "${KEEP:-}" ] && echo "kept in $work" || trap 'rm -rf "$work"' EXIT
git clone --quiet . "$work/clone"
cd "$work/clone"
echo "commit $(git rev-parse --short HEAD), $(nproc) cores, $(lscpu | sed -n 's/^Model name: *//p')"

timed() { # label, command...: prints the label and the wall time in minutes
    local label=$1 start end
    shift
    start=$(date +%s)
    "$@" > "$work/$label.log" 2>&1 || { tail -30 "$work/$label.log"; echo "$label failed" >&2; exit 1; }
    end=$(date +%s)
    awk -v l="$label" -v s=$((end - start)) 'BEGIN { printf "%-44s %5.1f min\n", l, s / 60 }'
}

timed "cargo test --workspace --no-run (compile)" cargo test --workspace --no-run
timed "cargo test --workspace (run)" cargo test --workspace
printf '%-44s %5s\n' "target/ after the tests" "$(du -sh target | cut -f1)"
timed "daemon without Rerun, release (own target)" \
    env CARGO_TARGET_DIR="$work/target-daemon" cargo build --release -p ergodic-daemon --no-default-features
if [ "${1:-}" = --release-workspace ]; then
    timed "cargo build --release --workspace (own target)" \
        env CARGO_TARGET_DIR="$work/target-release" cargo build --release --workspace
fi
