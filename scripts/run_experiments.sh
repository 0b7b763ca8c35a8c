#!/usr/bin/env bash
# Runs the paper's three experiments with `isoneedle study` and writes docs/RESULTS.md from them
# (scripts/make_results.py). Usage: scripts/run_experiments.sh [ISONEEDLE_BINARY] [OUT_DIR] [TRIALS]
#   ISONEEDLE_BINARY  default build/host/isoneedle;  OUT_DIR default out/experiments;  TRIALS (liver) default 2
# Environment: JOBS (parallel runs, default 2), TIMING_SIZES (default "2000 5000"; add 10000 on a big machine).
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${1:-build/host/isoneedle}
out=${2:-out/experiments}
trials=${3:-2}
jobs=${JOBS:-2}
sizes=${TIMING_SIZES:-"2000 5000"}
mkdir -p "$out"

run() {  # run FOLDER COMMAND...: records the command beside its results
  local folder=$1; shift
  rm -rf "$folder"; mkdir -p "$folder"
  echo "isoneedle ${*:2}" > "$folder.command"
  "$@"
  mv "$folder.command" "$folder/command.txt"
}

run "$out/curve" "$bin" study scenarios/gel_curve.jsonc --methods iso,virtual --trials 1 --jobs "$jobs" --out "$out/curve"
run "$out/liver" "$bin" study scenarios/liver_500.jsonc scenarios/liver_1000.jsonc scenarios/liver_1500.jsonc \
  --methods iso,virtual --trials "$trials" --jobs "$jobs" --out "$out/liver"
timing=()
for n in $sizes; do timing+=("scenarios/liver_timing_$n.jsonc"); done
run "$out/timing" "$bin" study "${timing[@]}" --methods iso,virtual --trials 1 --jobs "$jobs" --out "$out/timing"
/usr/bin/python3 scripts/make_results.py --curve "$out/curve" --liver "$out/liver" --timing "$out/timing" \
  --notes docs/results/notes.md --out docs/RESULTS.md
