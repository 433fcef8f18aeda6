#!/usr/bin/env bash
# Reruns the measurements of docs/RESULTS.md and writes their output into its
# "Latest rerun" sections (between the `results.sh:NAME:begin/end` markers), each with
# the date (UTC), the machine (architecture, CPU model, core count, load average), the
# commit and the exact command.
#
#   scripts/results.sh                      # all parts: accuracy, loadtest, reader
#   scripts/results.sh accuracy             # only the steady-state accuracy test (minutes)
#   scripts/results.sh loadtest reader      # several parts
#
# Slow, and not run in CI: the load-test part takes about 15 minutes with the default
# durations and wants the machine to itself (it measures latency and CPU per sample);
# LATENCY_S (30) and CAPACITY_S (60) shorten it, CAPACITY_DRIVES (4,8,16,24,32) changes
# the drive counts. The figures a change is judged by are the curated ones above those
# sections; this script gives the raw output to compare with them.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
results=docs/RESULTS.md

parts=("$@")
if [[ ${#parts[@]} -eq 0 ]]; then
  parts=(accuracy loadtest reader)
fi
for p in "${parts[@]}"; do
  case "$p" in
    accuracy | loadtest | reader) ;;
    *)
      echo "unknown part '$p' (accuracy, loadtest, reader)" >&2
      exit 2
      ;;
  esac
done

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

# The machine, once per part (the load average changes).
machine() {
  local cpu cores load
  cpu=$(grep -m1 '^model name' /proc/cpuinfo 2>/dev/null | cut -d: -f2- | sed 's/^ *//')
  cores=$(grep -c '^processor' /proc/cpuinfo 2>/dev/null || nproc)
  load=$(cut -d' ' -f1-3 /proc/loadavg 2>/dev/null || echo unknown)
  printf '%s, %s, %s cores, Linux %s, load average %s' \
    "$(uname -m)" "${cpu:-unknown CPU}" "$cores" "$(uname -r)" "$load"
}

commit() {
  local c
  c=$(git rev-parse --short HEAD 2>/dev/null || echo unknown)
  if ! git diff --quiet HEAD -- 2>/dev/null; then
    c="$c with uncommitted changes"
  fi
  printf '%s' "$c"
}

# Output as it may appear in the repository: no absolute paths of this machine.
sanitize() {
  sed -e "s#$root/##g" -e "s#${HOME:-/nonexistent}/#~/#g"
}

# header NAME COMMAND...: the first lines of a section.
header() {
  local title=$1
  shift
  printf '### %s\n\n' "$title"
  printf -- '- date: %s\n' "$(date -u '+%Y-%m-%d %H:%M UTC')"
  printf -- '- machine: %s\n' "$(machine)"
  printf -- '- commit: %s\n' "$(commit)"
  printf -- '- command: `%s`\n\n' "$*"
}

# replace NAME FILE: put FILE between the markers of section NAME in docs/RESULTS.md.
replace() {
  python3 - "$results" "$1" "$2" <<'EOF'
import sys
path, name, body_file = sys.argv[1:4]
text = open(path, encoding="utf-8").read()
begin = f"<!-- results.sh:{name}:begin -->"
end = f"<!-- results.sh:{name}:end -->"
a, b = text.find(begin), text.find(end)
if a < 0 or b < a:
    sys.exit(f"{path}: markers of section {name} not found")
body = open(body_file, encoding="utf-8").read().strip()
while "\n\n\n" in body:
    body = body.replace("\n\n\n", "\n\n")
text = text[: a + len(begin)] + "\n" + body + "\n" + text[b:]
open(path, "w", encoding="utf-8").write(text)
EOF
  echo "docs/RESULTS.md: section '$1' written"
}

run_accuracy() {
  local cmd=(cargo test -p pmtemp-service --release --test calibrate_e2e -- --nocapture --test-threads 1)
  local out=$work/accuracy.txt body=$work/accuracy.md
  header "Steady-state accuracy" "${cmd[*]}" > "$body"
  local rc=0
  "${cmd[@]}" > "$out" 2>&1 || rc=$?
  {
    echo 'RMS / max |error| in °C over valid steady samples, as the test prints them:'
    echo
    # The tables the test prints, and its one-line findings (flux bend, heating rate).
    grep -E '^\||^stage 1|^magnet heating rate|^test result|^test .* (ok|FAILED)$' "$out" | sanitize || true
    if [[ $rc -ne 0 ]]; then
      echo
      echo "**The test failed (exit $rc).** Its last lines:"
      echo
      echo '```'
      tail -20 "$out" | sanitize
      echo '```'
    fi
  } >> "$body"
  replace accuracy "$body"
}

run_loadtest() {
  cargo build --release -p pmtemp-service --bin pmtemp
  local pmtemp=${CARGO_TARGET_DIR:-target}/release/pmtemp body=$work/loadtest.md
  local latency_s=${LATENCY_S:-30} capacity_s=${CAPACITY_S:-60}
  local drives=${CAPACITY_DRIVES:-4,8,16,24,32}
  local lat=(loadtest --rate 20000 --duration "$latency_s" --transport both --wait event
    --subscriber event --event socket,semaphore --rt-priority 50 --report "$work/latency")
  local cap=(loadtest --capacity --capacity-drives "$drives" --strategy timer
    --duration "$capacity_s" --transport both --rt-priority 50 --json --report "$work/capacity")
  : > "$body"
  {
    header "Load test: one drive, 20 kHz, event-driven" "pmtemp ${lat[*]/#$work\//DIR/}"
  } >> "$body"
  if "$pmtemp" "${lat[@]}" > "$work/latency.log" 2>&1; then
    # The report's own title and command line are replaced by the header above.
    sed -e '1,/^$/d' "$work/latency/loadtest.md" | sed -e '/^`.*loadtest .*`$/d' |
      sed -e 's/^## /#### /' | sanitize >> "$body"
  else
    { echo '**The run failed.** Its last lines:'; echo; echo '```'; tail -20 "$work/latency.log" | sanitize; echo '```'; } >> "$body"
  fi
  echo >> "$body"
  header "Load test: several drives, capacity" "pmtemp ${cap[*]/#$work\//DIR/}" >> "$body"
  if "$pmtemp" "${cap[@]}" > "$work/capacity.log" 2>&1; then
    sed -e '1,/^$/d' "$work/capacity/cabinet.md" | sed -e '/^`.*loadtest .*`$/d' |
      sed -e 's/^## /#### /' | sanitize >> "$body"
  else
    { echo '**The run failed.** Its last lines:'; echo; echo '```'; tail -20 "$work/capacity.log" | sanitize; echo '```'; } >> "$body"
  fi
  # Report paths of the temporary directory mean nothing once it is gone.
  sed -i -e "s#$work/#DIR/#g" "$body"
  replace loadtest "$body"
}

run_reader() {
  local cmd=(cargo bench -p pmtemp-recording --bench recording -- _read)
  local out=$work/reader.txt body=$work/reader.md
  header "Recording read throughput" "${cmd[*]}" > "$body"
  local rc=0
  "${cmd[@]}" > "$out" 2>&1 || rc=$?
  {
    echo "criterion's estimates (low, mean, high) per case; \`thrpt\` in rows per second:"
    echo
    echo '```'
    grep -E '^(csv_read|columnar_read)/|^ +(time|thrpt):' "$out" | sanitize || true
    echo '```'
    if [[ $rc -ne 0 ]]; then
      echo
      echo "**The benchmark failed (exit $rc).** Its last lines:"
      echo
      echo '```'
      tail -20 "$out" | sanitize
      echo '```'
    fi
  } >> "$body"
  replace reader "$body"
}

for p in "${parts[@]}"; do
  echo "== $p"
  "run_$p"
done
