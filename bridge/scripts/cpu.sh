#!/usr/bin/env bash
# Bridge CPU per cabinet of 4 drives at 20 kHz: utime + stime of the bridge (and of the
# daemon and producer, for scale) over WINDOW_S seconds, with a router and a watcher,
# all on loopback; prints the watcher's alarm SUMMARY too. Set-up shared with
# latency.sh: plant.sh (RT=1 for SCHED_FIFO, KEEP=dir keeps every process's output).
#   cargo build --release -p pmtemp-service -p pmtemp-bridge
#   bridge/scripts/cpu.sh                 # POLL_MS=2 WINDOW_S=25 PORT=17557 to vary
set -u
PORT=${PORT:-17557}
NS_PREFIX=brcpu
source "$(dirname "$0")/plant.sh"
write_configs 120 130 150
start_router
start_daemon
sleep 1
start_producer --scenario demo-heatup
start_bridge
start_watch
sleep 5
tick=$(getconf CLK_TCK)
read_cpu() { awk '{print $14+$15}' /proc/$1/stat; }
b0=$(read_cpu $BP); d0=$(read_cpu $SP); p0=$(read_cpu $PP); t0=$(date +%s.%N)
sleep ${WINDOW_S:-25}
b1=$(read_cpu $BP); d1=$(read_cpu $SP); p1=$(read_cpu $PP); t1=$(date +%s.%N)
# CPU ticks per bridge thread (Zenoh's are tx-*, rx-*, net-*, app-*).
for t in /proc/$BP/task/*; do echo "$(cat $t/comm) $(awk '{print $14+$15}' $t/stat)"; done | sort | awk '{a[$1]+=$2} END {for (k in a) print "thread", k, a[k], "ticks"}'
stop_plant
python3 - "$b0" "$b1" "$d0" "$d1" "$p0" "$p1" "$t0" "$t1" "$tick" <<'EOF2'
import sys
b0,b1,d0,d1,p0,p1=map(float,sys.argv[1:7]); t0,t1=map(float,sys.argv[7:9]); tick=float(sys.argv[9])
w=t1-t0
for name,a,b in (("bridge",b0,b1),("daemon",d0,d1),("producer",p0,p1)):
    print(f"{name}: {(b-a)/tick:.2f} s CPU in {w:.1f} s = {100*(b-a)/tick/w:.2f} % of a core")
EOF2
grep "^SUMMARY" watch.out
