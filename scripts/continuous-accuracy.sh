#!/usr/bin/env bash
# Needs python3 (to format the JSON summaries). Reproduces docs/RESULTS.md's table "Every table kind, every recording": simulates the
# calibration set, the thermal-identification run and the duty-cycle recordings,
# calibrates (with and without the thermal model), diagnoses the thermal-identification
# run together with a heat run of the inverter (`heat-run`: the heatsink swept 25..105 °C,
# which the calibration bench held near 40 °C), which also raises each table's sigma to
# its held-out ΔVq error, and scores
# `pmtemp estimate` on every recording with every table file.
#
#   scripts/continuous-accuracy.sh [WORKDIR]     # default: a temporary directory
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
cargo build --release -p pmtemp-service --bin pmtemp
pmtemp=$root/target/release/pmtemp
work=${1:-$(mktemp -d)}
mkdir -p "$work"
cd "$work"
for s in backemf staircase-30 staircase-70 grid-30 grid-70 thermal-id heat-run \
  drive-cycle-2k drive-cycle-10k drive-cycle-gaps standstill steps-2k steps-2k-400ms validate-wide; do
  [[ -f $s.pmrec ]] || "$pmtemp" simulate --scenario "$s" --out "$s.pmrec" >/dev/null
done
cal=(backemf.pmrec staircase-30.pmrec staircase-70.pmrec grid-30.pmrec grid-70.pmrec)
motor=$root/service/assets/default-motor.toml
"$pmtemp" calibrate --motor "$motor" --data "${cal[@]}" --thermal-data thermal-id.pmrec \
  --out thermal.pmtt >/dev/null 2>&1
"$pmtemp" diagnose --tables thermal.pmtt --data thermal-id.pmrec heat-run.pmrec --out diagnosed.pmtt \
  --quiet | grep -E "effect found|term|sigma" || true
cat >row.py <<'PY'
import json, sys
c = json.load(sys.stdin)["continuous"]
pct = lambda x: "n/a" if x is None else "%.1f %%" % (100 * x)
m, l, v, u, a = (c[k] for k in ("moving", "low_speed", "valid_error", "uncertainty", "after_restart"))
print("| `%s` | %s | %s (%s) | %.2f / %.2f | %s / %s | %.2f |" % (
    sys.argv[1], sys.argv[2], pct(m["coverage"]), pct(l["coverage"]), v["rms_c"],
    v["max_abs_c"], pct(u["within_1_sigma"]), pct(u["within_2_sigma"]), a["max_abs_c"]))
PY
printf '| recording | tables | coverage moving (low speed) | RMS / max °C | within ±1σ / ±2σ | first s after start: max °C |\n|---|---|---|---|---|---|\n'
for s in validate-wide steps-2k steps-2k-400ms drive-cycle-2k drive-cycle-10k drive-cycle-gaps standstill; do
  for t in builtin thermal.pmtt diagnosed.pmtt; do
    "$pmtemp" estimate --tables "$t" --data "$s.pmrec" --out est.csv --json |
      python3 "$work/row.py" "$s" "$t"
  done
done
