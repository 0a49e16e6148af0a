#!/usr/bin/env bash
# The durability tests (e2e/tests/durability.rs): a full disk (tmpfs) and a power cut (an
# ext4 image on a loop device). They need root, tmpfs and loop devices; mkfs.ext4 and losetup
# are installed here with apt-get when missing. Without root or loop devices the tests print
# "SKIP ..." and pass.
# Usage: sudo scripts/durability-tests.sh
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v mkfs.ext4 > /dev/null || ! command -v losetup > /dev/null; then
    if [ "$(id -u)" = 0 ] && command -v apt-get > /dev/null; then
        apt-get install -y e2fsprogs util-linux
    else
        echo "mkfs.ext4 or losetup missing: apt-get install e2fsprogs util-linux" >&2
    fi
fi
# The tests start the real binaries from the target directory.
cargo build --profile test -p ergodic-daemon --bin ergodicd
cargo test -p ergodic-e2e --test e2e durability:: -- --nocapture --test-threads 1
