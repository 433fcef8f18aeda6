#!/usr/bin/env bash
# Alarm latency over many alarms: one cabinet of 4 drives at 20 kHz, a router, a bridge
# and a watcher on loopback. The producer runs CYCLES times for RUN_S seconds with a
# pause between: each run restarts a 180x fast heat-up from 40 degC, so every drive
# raises Recovered, Warn, Derate (and Trip) level alarms and Running/Stale state alarms.
# Latency: the daemon's publish of the estimate (or status) that raised an alarm ->
# the watcher (`latency_ms`, SUMMARY line). RT=1 (default) runs the daemon and producer
# at SCHED_FIFO 40/45, bridge, router and watcher at 20 (needs root or CAP_SYS_NICE);
# RT=0 all at normal priority.
#   cargo build --release -p pmtemp-service -p pmtemp-bridge
#   bridge/scripts/latency.sh            # CYCLES=20 RUN_S=3 POLL_MS=2 PORT=17567 RT=1
set -u
B=${B:-$(cd "$(dirname "$0")/../.." && pwd)/target/release}
PORT=${PORT:-17567}
RT=${RT:-1}
NS=brlat-$$
DIR=$(mktemp -d)
trap 'rm -rf "$DIR"' EXIT
cd "$DIR"
if [ "$RT" = 1 ]; then
    DAEMON_RT=$'[rt]\nsched_fifo_priority = 40'
    PROD_RT=(--rt-priority 45)
    BRIDGE_RT="sched_fifo_priority = 20"
    Z_RT=(--rt-priority 20)
else
    DAEMON_RT="" PROD_RT=() BRIDGE_RT="" Z_RT=()
fi
cat > pmtemp.toml <<EOF
namespace = "$NS"
log_level = "warn"
staleness_timeout_ms = 500.0
$DAEMON_RT
EOF
for d in 0 1 2 3; do printf '[[drives]]\nid = %d\ntables = "builtin"\n' $d >> pmtemp.toml; done
cat > heat.toml <<EOF
name = "latency-heat"
description = "heavy load, thermal time scale 180: through 50, 60, 70 degC in seconds"
seed = 52
sample_rate_hz = 20000
[thermal]
time_scale = 180
coolant_c = 40
initial_magnet_c = 40
initial_winding_c = 40
initial_heatsink_c = 40
[[steps]]
label = "heavy"
speed_rpm = 3600
id_a = -140
iq_a = 200
hold_s = 60
EOF
cat > bridge.toml <<EOF
site = "plant"
cabinet = "cab1"
drives = [0, 1, 2, 3]
namespace = "$NS"
poll_interval_ms = ${POLL_MS:-2.0}
$BRIDGE_RT
[protection]
warn_c = 50
derate_c = 60
trip_c = 70
hysteresis_c = 0.5
max_age_ms = 200
[zenoh]
connect = ["tcp/127.0.0.1:$PORT"]
EOF
$B/pmtemp-bridge router --listen tcp/127.0.0.1:$PORT "${Z_RT[@]}" > router.out 2> router.err & RP=$!
$B/pmtemp serve --config pmtemp.toml > serve.out 2> serve.err & SP=$!
sleep 1
$B/pmtemp-bridge run --config bridge.toml > bridge.out 2> bridge.err & BP=$!
$B/pmtemp-bridge watch --zenoh tcp/127.0.0.1:$PORT --plain --interval-ms 5000 "${Z_RT[@]}" > watch.out 2> watch.err & WP=$!
sleep 2
for i in $(seq 1 "${CYCLES:-20}"); do
    $B/pmtemp produce --namespace $NS --drive 0 --drives 4 --scenario heat.toml \
        --duration "${RUN_S:-3}" "${PROD_RT[@]}" > prod.out 2> prod.err
    sleep 1
done
kill $WP; sleep 0.5; kill $BP; sleep 0.5; kill $SP $RP; wait 2>/dev/null
grep -h "SCHED_FIFO\|WARN" bridge.err watch.err router.err | head -5
echo "alarms raised by the bridge: $(grep -c ' alarm ' bridge.err)"
grep "^SUMMARY" watch.out
