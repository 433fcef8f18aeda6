#!/usr/bin/env bash
# Calibration throughput at full size: one hour of 10 kHz bench recording (36 M rows,
# 16 channels, binary .pmrec, about 4.6 GB) through `pmtemp calibrate`.
#
# The recording cycles what calibration needs (zero-current holds at four speeds, the
# three sign-condition staircases, an (id, iq) grid) for an hour while the magnet
# temperature follows a 20 -> 90 -> 20 °C triangle every 10 minutes, so every stage and
# both tables (30 and 70 °C) find their segments in one file.
#
#   scripts/bench-calibration-hour.sh [WORKDIR]     # default: target/bench-hour
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-target/bench-hour}
mkdir -p "$work"
cargo build --release -p pmtemp-service --bin pmtemp
pmtemp=target/release/pmtemp

scenario="$work/hour.toml"
{
  echo 'name = "calibration-hour"'
  echo 'description = "One hour at 10 kHz: zero current, staircases and a grid, cycled while the magnet follows a 20-90 degC triangle."'
  echo 'seed = 7'
  echo 'sample_rate_hz = 10000'
  echo '[thermal]'
  echo 'coolant_c = 30'
  echo 'heatsink_c = 40'
  echo 'winding_c = { points = [[0, 20], [300, 90], [600, 20], [900, 90], [1200, 20], [1500, 90], [1800, 20], [2100, 90], [2400, 20], [2700, 90], [3000, 20], [3300, 90], [3600, 20]] }'
  echo 'magnet_c = { points = [[0, 20], [300, 90], [600, 20], [900, 90], [1200, 20], [1500, 90], [1800, 20], [2100, 90], [2400, 20], [2700, 90], [3000, 20], [3300, 90], [3600, 20]] }'
  for _ in $(seq 1 32); do
    cat <<'BLOCK'
[[steps]]
speed_rpm = [1200, 1800, 2400, 3600]
id_a = 0
iq_a = 0
hold_s = 0.6
[[steps]]
speed_rpm = [1200, 1800, 2400, 3600]
id_a = [-10, -20, -30, -50, -75, -100, -150, -200]
iq_a = 0
hold_s = 0.5
[[steps]]
speed_rpm = [1200, 1800, 2400, 3600]
id_a = 0
iq_a = [10, 20, 30, 50, 75, 100, 150, 200, -10, -20, -30, -50, -75, -100, -150, -200]
hold_s = 0.5
[[steps]]
speed_rpm = [1200, 1800, 2400, 3600]
id_a = [0, -25, -50, -75, -100, -150]
iq_a = [-150, -100, -50, -25, 0, 25, 50, 100, 150, 200]
hold_s = 0.25
BLOCK
  done
} > "$scenario"

rec="$work/hour.pmrec"
"$pmtemp" simulate --scenario "$scenario" --duration 3600 --out "$rec"
ls -l "$rec"
/usr/bin/time -v "$pmtemp" calibrate --motor service/assets/default-motor.toml --data "$rec" \
  --out "$work/hour.pmtt" 2> "$work/time.txt" | tail -n 3
grep -E "Elapsed|Maximum resident" "$work/time.txt"
