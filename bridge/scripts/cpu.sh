#!/usr/bin/env bash
# Bridge CPU per cabinet of 4 drives at 20 kHz: utime + stime of the bridge (and of the
# daemon and producer, for scale) over WINDOW_S seconds, with a router and a watcher,
# all on loopback; prints the watcher's alarm SUMMARY too.
#   cargo build --release -p pmtemp-service -p pmtemp-bridge
#   bridge/scripts/cpu.sh                 # POLL_MS=2 WINDOW_S=25 PORT=17557 to vary
set -u
B=${B:-$(cd "$(dirname "$0")/../.." && pwd)/target/release}
PORT=${PORT:-17557}
NS=brcpu-$$
DIR=$(mktemp -d)
trap 'rm -rf "$DIR"' EXIT
cd "$DIR"
cat > pmtemp.toml <<EOF
namespace = "$NS"
log_level = "warn"
staleness_timeout_ms = 500.0
[[drives]]
id = 0
tables = "builtin"
[[drives]]
id = 1
tables = "builtin"
[[drives]]
id = 2
tables = "builtin"
[[drives]]
id = 3
tables = "builtin"
EOF
cat > bridge.toml <<EOF
site = "plant"
cabinet = "cab1"
drives = [0, 1, 2, 3]
namespace = "$NS"
poll_interval_ms = ${POLL_MS:-2.0}
[protection]
warn_c = 120
derate_c = 130
trip_c = 150
[zenoh]
connect = ["tcp/127.0.0.1:$PORT"]
EOF
$B/pmtemp-bridge router --listen tcp/127.0.0.1:$PORT > router.out 2> router.err & RP=$!
$B/pmtemp serve --config pmtemp.toml > serve.out 2> serve.err & SP=$!
sleep 1
$B/pmtemp produce --namespace $NS --drive 0 --drives 4 --scenario demo-heatup > prod.out 2> prod.err & PP=$!
$B/pmtemp-bridge run --config bridge.toml > bridge.out 2> bridge.err & BP=$!
$B/pmtemp-bridge watch --zenoh tcp/127.0.0.1:$PORT --plain --interval-ms 5000 > watch.out 2> watch.err & WP=$!
sleep 5
tick=$(getconf CLK_TCK)
read_cpu() { awk '{print $14+$15}' /proc/$1/stat; }
b0=$(read_cpu $BP); d0=$(read_cpu $SP); p0=$(read_cpu $PP); t0=$(date +%s.%N)
sleep ${WINDOW_S:-25}
b1=$(read_cpu $BP); d1=$(read_cpu $SP); p1=$(read_cpu $PP); t1=$(date +%s.%N)
# CPU ticks per bridge thread (Zenoh's are tx-*, rx-*, net-*, app-*).
for t in /proc/$BP/task/*; do echo "$(cat $t/comm) $(awk '{print $14+$15}' $t/stat)"; done | sort | awk '{a[$1]+=$2} END {for (k in a) print "thread", k, a[k], "ticks"}'
kill $WP; sleep 0.5; kill $PP $BP; sleep 0.5; kill $SP $RP; wait 2>/dev/null
python3 - "$b0" "$b1" "$d0" "$d1" "$p0" "$p1" "$t0" "$t1" "$tick" <<'EOF'
import sys
b0,b1,d0,d1,p0,p1=map(float,sys.argv[1:7]); t0,t1=map(float,sys.argv[7:9]); tick=float(sys.argv[9])
w=t1-t0
for name,a,b in (("bridge",b0,b1),("daemon",d0,d1),("producer",p0,p1)):
    print(f"{name}: {(b-a)/tick:.2f} s CPU in {w:.1f} s = {100*(b-a)/tick/w:.2f} % of a core")
EOF
grep "^SUMMARY" watch.out
