# Sourced by latency.sh and cpu.sh: one cabinet of 4 drives (a daemon), a Zenoh router,
# the cabinet's bridge and a watcher, all on loopback in a temporary directory.
# Before sourcing set PORT (the router's TCP port) and NS_PREFIX; optional:
#   RT=1      daemon and producer at SCHED_FIFO 40/45, bridge, router and watcher at 20
#             (needs root or CAP_SYS_NICE); RT=0 (default) all at normal priority
#   POLL_MS   the bridge's poll_interval_ms (2.0)
#   KEEP=dir  copy every process's output there at exit (else it goes with the tmp dir)
#   B         the directory of the pmtemp and pmtemp-bridge binaries (target/release)
# Then: write_configs WARN DERATE TRIP [protection lines...], start_router,
# start_daemon, start_bridge, start_watch, produce ARGS... (in the foreground) or
# start_producer ARGS..., stop_plant.
B=${B:-$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)/target/release}
RT=${RT:-0}
NS=$NS_PREFIX-$$
DIR=$(mktemp -d)
keep_logs() {
    if [ -n "${KEEP:-}" ]; then
        mkdir -p "$KEEP" && cp "$DIR"/*.out "$DIR"/*.err "$DIR"/*.toml "$KEEP"/ 2>/dev/null
    fi
}
trap 'keep_logs; rm -rf "$DIR"' EXIT
cd "$DIR" || exit 1
if [ "$RT" = 1 ]; then
    DAEMON_RT=$'[rt]\nsched_fifo_priority = 40'
    PROD_RT=(--rt-priority 45)
    BRIDGE_RT="sched_fifo_priority = 20"
    Z_RT=(--rt-priority 20)
else
    DAEMON_RT="" PROD_RT=() BRIDGE_RT="" Z_RT=()
fi

# pmtemp.toml (4 drives, builtin tables) and bridge.toml with the given thresholds.
write_configs() {
    local warn=$1 derate=$2 trip=$3
    shift 3
    cat > pmtemp.toml <<TOML
namespace = "$NS"
log_level = "warn"
staleness_timeout_ms = 500.0
$DAEMON_RT
TOML
    for d in 0 1 2 3; do printf '[[drives]]\nid = %d\ntables = "builtin"\n' $d >> pmtemp.toml; done
    cat > bridge.toml <<TOML
site = "plant"
cabinet = "cab1"
drives = [0, 1, 2, 3]
namespace = "$NS"
poll_interval_ms = ${POLL_MS:-2.0}
$BRIDGE_RT
[protection]
warn_c = $warn
derate_c = $derate
trip_c = $trip
$(printf '%s\n' "$@")
[zenoh]
connect = ["tcp/127.0.0.1:$PORT"]
TOML
}

start_router() {
    $B/pmtemp-bridge router --listen tcp/127.0.0.1:$PORT "${Z_RT[@]}" > router.out 2> router.err &
    RP=$!
}
start_daemon() {
    $B/pmtemp serve --config pmtemp.toml > serve.out 2> serve.err &
    SP=$!
}
start_bridge() {
    $B/pmtemp-bridge run --config bridge.toml > bridge.out 2> bridge.err &
    BP=$!
}
start_watch() {
    $B/pmtemp-bridge watch --zenoh tcp/127.0.0.1:$PORT --plain --interval-ms 5000 "${Z_RT[@]}" \
        > watch.out 2> watch.err &
    WP=$!
}
# All 4 drives; prod.out/prod.err hold the last run's output.
produce() {
    $B/pmtemp produce --namespace $NS --drive 0 --drives 4 "${PROD_RT[@]}" "$@" > prod.out 2> prod.err
}
start_producer() {
    $B/pmtemp produce --namespace $NS --drive 0 --drives 4 "${PROD_RT[@]}" "$@" \
        > prod.out 2> prod.err &
    PP=$!
}
# The watcher first (it prints its SUMMARY on exit, so it must not lose the bridge
# first), then the bridge, then the rest.
stop_plant() {
    kill $WP; sleep 0.5
    kill $BP ${PP:-}; sleep 0.5
    kill $SP $RP; wait 2>/dev/null
}
