#!/usr/bin/env bash
# Soak test (not in CI): producer and daemon as separate processes at 20 kHz for a long
# time (default 600 s). Every 10 s it samples the daemon's resident memory (VmRSS from
# /proc/<pid>/status) and its status (`pmtemp watch --once`). It fails (exit 1) if
#   * the daemon's RSS grows by more than MAX_RSS_GROWTH_KB between the first sample after
#     the warm-up (WARMUP_S) and the end,
#   * any sample is lost (status `lost`), or the daemon counted fewer samples than the
#     producer published,
#   * the daemon or the producer dies or exits with an error.
#
# Usage:  scripts/soak.sh [DURATION_S]          (default 600 = 10 minutes)
# Env:    PMTEMP_BIN (default target/release/pmtemp, built if missing),
#         MAX_RSS_GROWTH_KB (default 1024), WARMUP_S (default 30), RATE_HZ (default 20000)
#
# Run it as root (or with CAP_SYS_NICE) on an otherwise quiet machine: both processes ask
# for SCHED_FIFO; without it a loaded machine can stall them long enough to overflow
# the daemon's 410 ms sample buffer, which the soak then reports as loss.
set -euo pipefail
cd "$(dirname "$0")/.."

DURATION_S=${1:-600}
RATE_HZ=${RATE_HZ:-20000}
MAX_RSS_GROWTH_KB=${MAX_RSS_GROWTH_KB:-1024}
WARMUP_S=${WARMUP_S:-30}
BIN=${PMTEMP_BIN:-target/release/pmtemp}
if [[ -z "${PMTEMP_BIN:-}" ]]; then
    cargo build --release -q -p pmtemp-service --bin pmtemp
fi
if (( WARMUP_S + 20 > DURATION_S )); then
    WARMUP_S=$(( DURATION_S / 3 ))
fi

tmp=$(mktemp -d)
ns="soak-$$"
daemon_pid=""
producer_pid=""
cleanup() {
    [[ -n "$producer_pid" ]] && kill -TERM "$producer_pid" 2>/dev/null || true
    [[ -n "$daemon_pid" ]] && kill -TERM "$daemon_pid" 2>/dev/null || true
    wait 2>/dev/null || true
    rm -rf "$tmp"
}
trap cleanup EXIT

cat > "$tmp/pmtemp.toml" <<EOF
namespace = "$ns"
log_level = "warn"
# Rides out the scheduling stalls of a shared machine without resetting the estimator.
staleness_timeout_ms = 500.0
publish_decimation = 1

[rt]
sched_fifo_priority = 40

[[drives]]
id = 0
tables = "builtin"
EOF

# A varying load for the whole run, so that every table cell and code path keeps working.
repeat=$(( DURATION_S / 40 + 2 ))
cat > "$tmp/soak.toml" <<EOF
name = "soak"
description = "varying load for the soak test"
seed = 11
sample_rate_hz = $RATE_HZ

[thermal]
coolant_c = 40
initial_magnet_c = 40
initial_winding_c = 40
initial_heatsink_c = 40

[[steps]]
label = "load"
speed_rpm = [1500, 3000, 4500, 6000]
id_a = [-40, -100, -160]
iq_a = [60, 140, 220]
hold_s = 10
speed_ramp_s = 0.5
shuffle = true
repeat = $repeat
EOF

"$BIN" serve --config "$tmp/pmtemp.toml" > "$tmp/daemon.log" 2>&1 &
daemon_pid=$!
sleep 1
kill -0 "$daemon_pid" || { cat "$tmp/daemon.log"; echo "soak: daemon did not start"; exit 1; }

"$BIN" produce --namespace "$ns" --scenario "$tmp/soak.toml" --rate-hz "$RATE_HZ" \
    --duration "$DURATION_S" --wait-for-subscribers 1 --rt-priority 45 --log-level warn \
    > "$tmp/producer.out" 2> "$tmp/producer.log" &
producer_pid=$!

rss_kb() { awk '/^VmRSS:/ { print $2 }' "/proc/$1/status"; }
field() { sed -n "s/.* $1=\([^ ]*\).*/\1/p"; }

echo "soak: $DURATION_S s at $RATE_HZ Hz, namespace $ns, daemon pid $daemon_pid"
echo "    t_s  daemon_rss_kb  samples_in       lost  invalid  state"
start=$(date +%s)
baseline=""
max_rss=0
while kill -0 "$producer_pid" 2>/dev/null; do
    sleep 10
    kill -0 "$daemon_pid" 2>/dev/null || { cat "$tmp/daemon.log"; echo "soak: FAIL daemon died"; exit 1; }
    t=$(( $(date +%s) - start ))
    rss=$(rss_kb "$daemon_pid")
    line=$("$BIN" watch --namespace "$ns" --once --plain --wait-ms 2000 2>/dev/null || true)
    printf '%7d  %13d  %10s  %9s  %7s  %s\n' "$t" "$rss" "$(field samples_in <<<"$line")" \
        "$(field lost <<<"$line")" "$(field invalid <<<"$line")" "$(field status <<<"$line")"
    (( rss > max_rss )) && max_rss=$rss
    if [[ -z "$baseline" ]] && (( t >= WARMUP_S )); then
        baseline=$rss
    fi
done

if ! wait "$producer_pid"; then
    producer_pid=""
    cat "$tmp/producer.log"; echo "soak: FAIL producer exited with an error"; exit 1
fi
producer_pid=""
summary=$(grep '^{' "$tmp/producer.out" | tail -1)
produced=$(sed -n 's/.*"samples":\([0-9]*\).*/\1/p' <<<"$summary")
sleep 1
final=$("$BIN" watch --namespace "$ns" --once --plain --wait-ms 3000 || true)
end_rss=$(rss_kb "$daemon_pid")
samples_in=$(field samples_in <<<"$final")
lost=$(field lost <<<"$final")
echo "producer: $summary"
echo "daemon:   $final"
baseline=${baseline:-$end_rss}
growth=$(( end_rss - baseline ))
echo "daemon RSS: ${baseline} kB after warm-up, ${end_rss} kB at the end (growth ${growth} kB," \
     "max ${max_rss} kB, limit +${MAX_RSS_GROWTH_KB} kB)"

fail=0
if (( growth > MAX_RSS_GROWTH_KB )); then echo "soak: FAIL memory grew by ${growth} kB"; fail=1; fi
if [[ "$lost" != "0" ]]; then echo "soak: FAIL ${lost} samples lost"; fail=1; fi
if [[ -z "$produced" || "$samples_in" != "$produced" ]]; then
    echo "soak: FAIL the daemon counted ${samples_in:-?} samples, the producer sent ${produced:-?}"
    fail=1
fi
kill -TERM "$daemon_pid"
if ! wait "$daemon_pid"; then echo "soak: FAIL daemon did not stop cleanly"; fail=1; fi
daemon_pid=""
if (( fail )); then cat "$tmp/daemon.log" | tail -20; exit 1; fi
echo "soak: PASS"
