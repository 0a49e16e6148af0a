#!/usr/bin/env bash
# Remakes docs/demo.png from the current code: runs `ergodic demo` (release), then opens its
# recording in the real Rerun viewer, headless on Mesa's software Vulkan, and saves a
# screenshot. Installs what it needs (Debian packages and the rerun-sdk viewer) when missing.
# Extra arguments go to `ergodic demo`.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -e /usr/share/vulkan/icd.d/lvp_icd.x86_64.json ] && ! ls /usr/share/vulkan/icd.d/lvp_icd.*.json >/dev/null 2>&1; then
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get install -y mesa-vulkan-drivers libvulkan1 \
        || { $SUDO apt-get update && $SUDO apt-get install -y mesa-vulkan-drivers libvulkan1; }
fi
if ! rerun --version 2>/dev/null | grep -q "0.36.3"; then
    python3 -m pip install --quiet rerun-sdk==0.36.3
fi
cargo build --release --workspace
mkdir -p target/demo
# The picture is of whatever the demo did: a failed insertion is shown too (and said below).
target/release/ergodic demo --out target/demo/demo.rrd "$@" || echo "note: the demo reported a failure (above); the screenshot shows that run"
python3 scripts/screenshot.py target/demo/demo.rrd docs/demo.png 1600x1000
