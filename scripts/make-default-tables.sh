#!/usr/bin/env bash
# Regenerates service/assets/default-tables.bin, the built-in tables of the daemon and
# `pmtemp demo`: simulates the paper's calibration recordings with the default motor
# (stage 1 back-EMF, stage 2-3 staircases and (id, iq) grids at 30 and 70 °C), then
# calibrates them with service/assets/default-motor.toml. With REPORT=DIR it also writes
# the calibration report, estimating the two validation recordings held out.
#
#   scripts/make-default-tables.sh            # tables only
#   REPORT=target/calibration-report scripts/make-default-tables.sh
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
cargo build --release -p pmtemp-service --bin pmtemp
pmtemp=$root/target/release/pmtemp
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
report=""
if [[ -n "${REPORT:-}" ]]; then
  mkdir -p "$REPORT"
  report=$(cd "$REPORT" && pwd)
fi
# Relative names inside the work directory: they are what the table file records as
# its source.
cd "$work"
data=()
for s in backemf staircase-30 staircase-70 grid-30 grid-70; do
  "$pmtemp" simulate --scenario "$s" --out "$s.pmrec"
  data+=("$s.pmrec")
done
extra=()
if [[ -n "$report" ]]; then
  for s in validate-constant validate-varying; do
    "$pmtemp" simulate --scenario "$s" --out "$s.pmrec"
  done
  extra=(--report "$report" --holdout validate-constant.pmrec validate-varying.pmrec)
fi
"$pmtemp" calibrate --motor "$root/service/assets/default-motor.toml" --data "${data[@]}" \
  --out "$root/service/assets/default-tables.bin" "${extra[@]}"
