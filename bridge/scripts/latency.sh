#!/usr/bin/env bash
# Alarm latency over many alarms: one cabinet of 4 drives at 20 kHz, a router, a bridge
# and a watcher on loopback. The producer runs CYCLES times for RUN_S seconds with a
# pause between: each run restarts a 180x fast heat-up from 40 degC, so every drive
# raises Recovered, Warn, Derate (and Trip) level alarms and Running/Stale state alarms.
# Latency: the daemon's publish of the estimate (or status) that raised an alarm ->
# the watcher (`latency_ms`, SUMMARY line), split into the part before the bridge raised
# it (`bridge_seen_*`: its poll wait) and the put through the router to the watcher
# (`zenoh_*`). RT=1 (default) runs the daemon and producer at SCHED_FIFO 40/45, bridge,
# router and watcher at 20 (needs root or CAP_SYS_NICE); RT=0 all at normal priority.
# Set-up shared with cpu.sh: plant.sh (KEEP=dir keeps every process's output).
#   cargo build --release -p pmtemp-service -p pmtemp-bridge
#   bridge/scripts/latency.sh            # CYCLES=20 RUN_S=3 POLL_MS=2 PORT=17567 RT=1
set -u
PORT=${PORT:-17567}
RT=${RT:-1}
NS_PREFIX=brlat
source "$(dirname "$0")/plant.sh"
write_configs 50 60 70 "hysteresis_c = 0.5" "max_age_ms = 200"
cat > heat.toml <<EOF2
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
EOF2
start_router
start_daemon
sleep 1
start_bridge
start_watch
sleep 2
for i in $(seq 1 "${CYCLES:-20}"); do
    produce --scenario heat.toml --duration "${RUN_S:-3}"
    sleep 1
done
stop_plant
grep -h "SCHED_FIFO\|WARN" bridge.err watch.err router.err | head -5
echo "alarms raised by the bridge: $(grep -c ' alarm ' bridge.err)"
grep "^SUMMARY" watch.out
