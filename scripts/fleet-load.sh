#!/usr/bin/env bash
# The fleet load row: a router host, D daemon hosts and D robot hosts, each a Linux network
# namespace on a bridge (10.202.0.0/24, addresses inside the namespaces only), over QUIC with
# mutual TLS; S sessions on each daemon, each driven by its own `ergodic drive --rate HZ` on
# the robot host facing that daemon. Prints each daemon's late steps (a round trip over one
# period) and the periods without a command, summed over its sessions, and the CPU the
# processes used. Needs root. Release binaries by default.
# STEP_IN_CALLBACK=false: the daemons' `step_in_callback` off (every state on its session's
# thread).
# Usage: [PROTO=tcp] [STEP_IN_CALLBACK=false] scripts/fleet-load.sh [DAEMONS=4] [SESSIONS=16] [HZ=100] [SECONDS=10] [SPEC] [BIN_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
daemons=${1:-4}
sessions=${2:-16}
hz=${3:-100}
seconds=${4:-10}
spec=${5:-examples/insertion-6d.toml}
bin=${6:-target/release}
steps=$((hz * seconds))
tag="fl$$"
w=$(mktemp -d "${TMPDIR:-/tmp}/ergodic-fleet.XXXXXX")
hosts=()
for i in $(seq 1 "$daemons"); do hosts+=("d$i" "r$i"); done
cleanup() {
    exec 2>/dev/null  # the killed processes' notices
    for h in router "${hosts[@]}"; do
        for p in $(ip netns pids "$tag-$h" 2>/dev/null); do kill -9 "$p" 2>/dev/null || true; done
        ip netns del "$tag-$h" 2>/dev/null || true
    done
    rm -rf "$w"
}
trap cleanup EXIT
ip netns add "$tag-router"
ip -n "$tag-router" link set lo up
ip -n "$tag-router" link add br0 type bridge
ip -n "$tag-router" addr add 10.202.0.1/24 dev br0
ip -n "$tag-router" link set br0 up
n=2
for h in "${hosts[@]}"; do
    ip netns add "$tag-$h"
    ip -n "$tag-$h" link set lo up
    ip link add "v$h" netns "$tag-router" type veth peer name eth0 netns "$tag-$h"
    ip -n "$tag-router" link set "v$h" master br0
    ip -n "$tag-router" link set "v$h" up
    ip -n "$tag-$h" addr add "10.202.0.$n/24" dev eth0
    ip -n "$tag-$h" link set eth0 up
    n=$((n + 1))
done
config/make-test-certs.sh "$w/certs" 10.202.0.1 "${hosts[@]}" >/dev/null
# PROTO=tcp: the same without TLS (its certificates are then unused), to see what QUIC costs.
ep=${PROTO:-quic}/10.202.0.1:7447
ip netns exec "$tag-router" "$bin/ergodic" router --listen "$ep" \
    --zenoh-config "$w/certs/router/zenoh.json5" >"$w/router.log" 2>&1 &
sleep 1
for i in $(seq 1 "$daemons"); do
    cat >"$w/d$i.toml" <<TOML
prefix = "fleet"
node = "d$i"
state_dir = "$w/state-d$i"
log_level = "warn"
step_in_callback = ${STEP_IN_CALLBACK:-true}
[limits]
max_sessions = $((sessions + 4))
[zenoh]
mode = "client"
connect = ["$ep"]
config_file = "$w/certs/d$i/zenoh.json5"
TOML
    ip netns exec "$tag-d$i" "$bin/ergodicd" --config "$w/d$i.toml" >"$w/d$i.log" 2>&1 &
done
as() { ip netns exec "$tag-$1" "$bin/ergodic" "${@:2}" --connect "$ep" --prefix fleet --zenoh-config "$w/certs/$1/zenoh.json5"; }
for i in $(seq 1 "$daemons"); do
    for s in $(seq 1 "$sessions"); do
        as "r$i" session create "s$i-$s" "$spec" --node "d$i" >/dev/null
    done
done
echo "$daemons daemons x $sessions sessions ($spec) at $hz Hz for $seconds s; creating done"
cpu0=$(awk '/^cpu /{print $2 + $3 + $4}' /proc/stat)
start=$(date +%s.%N)
drives=()
for i in $(seq 1 "$daemons"); do
    for s in $(seq 1 "$sessions"); do
        ip netns exec "$tag-r$i" /usr/bin/time -f "cpu %U %S" "$bin/ergodic" drive --session "s$i-$s" \
            --steps "$steps" --rate "$hz" --connect "$ep" --prefix fleet \
            --zenoh-config "$w/certs/r$i/zenoh.json5" >"$w/drive-$i-$s.log" 2>&1 &
        drives+=($!)
    done
done
for p in "${drives[@]}"; do wait "$p" || true; done
end=$(date +%s.%N)
# CPU seconds (user + system) by role: the daemons and the router still run; each drive
# wrote its own.
ticks() { for p in "$@"; do awk '{print $14 + $15}' "/proc/$p/stat"; done | awk '{s += $1} END {print s + 0}'; }
tk=$(getconf CLK_TCK)
dcpu=$(ticks $(for i in $(seq 1 "$daemons"); do ip netns pids "$tag-d$i"; done))
rcpu=$(ticks $(ip netns pids "$tag-router"))
cpu1=$(awk '/^cpu /{print $2 + $3 + $4}' /proc/stat)
echo
echo "| daemon | steps | late (over $((1000 / hz)) ms) | periods without a command | worst round trip (ms) |"
echo "|---|---|---|---|---|"
fails=0
for i in $(seq 1 "$daemons"); do
    cat "$w"/drive-"$i"-*.log | awk -v d="d$i" '
        /steps in/ {
            n += $1
            for (k = 1; k <= NF; k++) {
                if ($k == "max") { m = $(k + 1) / 1000; if (m > worst) worst = m }
                if ($k == "late,") late += $(k - 1)
                if ($k == "periods") missed += $(k - 1)
            }
            ok++
        }
        END { printf "| %s | %d | %d | %d | %.1f |\n", d, n, late, missed, worst }'
    fails=$((fails + $(grep -L "steps in" "$w"/drive-"$i"-*.log | wc -l)))
done
rob=$(cat "$w"/drive-*.log | awk '$1 == "cpu" {s += $2 + $3} END {print s + 0}')
awk -v a="$cpu0" -v b="$cpu1" -v s="$start" -v e="$end" -v hz="$tk" -v c="$(nproc)" \
    -v d="$dcpu" -v r="$rcpu" -v rob="$rob" \
    'BEGIN { printf "\nwall %.1f s; CPU busy %.0f%% of %d cores; CPU seconds: daemons %.1f (with the creates), router %.1f, robots %.1f\n", e - s, 100 * (b - a) / hz / (e - s) / c, c, d / hz, r / hz, rob }'
if [ "$fails" -gt 0 ]; then
    echo "$fails drives failed; their logs:"
    grep -L "steps in" "$w"/drive-*.log | head -3 | xargs tail -n 3
    exit 1
fi
