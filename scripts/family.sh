#!/usr/bin/env bash
# Family of machines: tests the estimator's error bar (uncertainty_c) on motors nobody
# tuned it for. Each machine (pmtemp_sim::family: drawn at random, seeded) goes through
# the flow a user runs: `pmtemp simulate` of its calibration bench and thermal
# identification, `pmtemp calibrate` without and with `--thermal-data`, `pmtemp
# estimate` of its scored recordings (held-out steady points without the thermal model,
# a drive cycle and a joined run with it, the joined run without it too); `pmtemp family`
# writes the machine's files and scores the estimates. Prints one row per machine, the
# worst machine per score and the pass count per target; all figures go to
# DIR/family.json.
#
#   scripts/family.sh [--machines N] [--first K] [--ids K,K,...] [--jobs J] [--out DIR] [--keep]
#
#   --machines N   machines first..first+N-1 (default 24)
#   --first K      first machine (default 0)
#   --ids LIST     exactly these machines instead (comma separated)
#   --jobs J       machines in parallel (default 1; each takes one core)
#   --out DIR      working and result directory (default target/family)
#   --keep         keep recordings and estimate CSVs (several hundred MB per machine)
#
# PMTEMP_BIN=path uses that binary instead of building target/release/pmtemp.
# Exit status 1 when a machine did not produce scores (its row says where it stopped).
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)

usage() {
  sed -n '12,19p' "$0" >&2
  exit 2
}
machines=24
first=0
ids=""
jobs=1
out="$root/target/family"
keep=0
while [[ $# -gt 0 ]]; do
  case "$1" in
    --machines) machines=${2:?--machines needs a number}; shift 2 ;;
    --first) first=${2:?--first needs a number}; shift 2 ;;
    --ids) ids=${2:?--ids needs a list}; shift 2 ;;
    --jobs) jobs=${2:?--jobs needs a number}; shift 2 ;;
    --out) out=${2:?--out needs a directory}; shift 2 ;;
    --keep) keep=1; shift ;;
    -h | --help) usage ;;
    *) echo "family.sh: unknown argument \`$1\`" >&2; usage ;;
  esac
done
for v in machines first jobs; do
  if ! [[ ${!v} =~ ^[0-9]+$ ]]; then
    echo "family.sh: --$v must be a whole number, found \`${!v}\`" >&2
    exit 2
  fi
done
if [[ $jobs -lt 1 ]]; then
  echo "family.sh: --jobs must be at least 1" >&2
  exit 2
fi
if [[ -n $ids ]]; then
  if ! [[ $ids =~ ^[0-9]+(,[0-9]+)*$ ]]; then
    echo "family.sh: --ids must be machine numbers separated by commas, found \`$ids\`" >&2
    exit 2
  fi
  list=${ids//,/ }
else
  list=$(seq "$first" $((first + machines - 1)))
fi

if [[ -n ${PMTEMP_BIN:-} ]]; then
  pmtemp=$PMTEMP_BIN
else
  cargo build --release -p pmtemp-service --bin pmtemp
  pmtemp=$root/target/release/pmtemp
fi
mkdir -p "$out"
out=$(cd "$out" && pwd)
# Results of an earlier run with other machines would mix into the report.
rm -rf "$out"/machine-* "$out/family.json"

# One machine, in its own directory; a failing step writes error.txt and stops it.
run_machine() {
  local k=$1
  local d=$out/machine-$k
  mkdir -p "$d"
  cd "$d"
  local started=$SECONDS
  step() {
    if ! "$@" >>log.txt 2>&1; then
      { echo "failed: pmtemp ${*:2}"; tail -n 5 log.txt; } >error.txt
      return 1
    fi
  }
  step "$pmtemp" family prepare --machine "$k" --dir . || return 0
  local s
  for s in backemf staircase-30 staircase-70 grid-30 grid-70 thermal-id; do
    step "$pmtemp" simulate --scenario "$s.toml" --out "$s.pmrec" || return 0
  done
  local cal=(backemf.pmrec staircase-30.pmrec staircase-70.pmrec grid-30.pmrec grid-70.pmrec)
  step "$pmtemp" calibrate --motor motor.toml --data "${cal[@]}" --out plain.pmtt --quiet || return 0
  step "$pmtemp" calibrate --motor motor.toml --data "${cal[@]}" --thermal-data thermal-id.pmrec \
    --out thermal.pmtt --quiet || return 0
  step "$pmtemp" estimate --tables plain.pmtt --data steady.pmrec --out steady-est.csv || return 0
  step "$pmtemp" estimate --tables thermal.pmtt --data cycle.pmrec --out cycle-est.csv || return 0
  step "$pmtemp" estimate --tables thermal.pmtt --data joined.pmrec --out joined-est.csv || return 0
  step "$pmtemp" estimate --tables plain.pmtt --data joined.pmrec --out joined_plain-est.csv || return 0
  step "$pmtemp" family score --dir . || return 0
  echo $((SECONDS - started)) >elapsed_s
  if [[ $keep -eq 0 ]]; then
    rm -f ./*.pmrec ./*-est.csv
  fi
  echo "machine $k: $(cat elapsed_s) s" >&2
}
export -f run_machine
export out pmtemp keep

printf '%s\n' $list | xargs -P "$jobs" -I{} bash -c 'run_machine "$1"' _ {}
"$pmtemp" family report --dir "$out"
if ls "$out"/machine-*/error.txt >/dev/null 2>&1; then
  exit 1
fi
