#!/usr/bin/env bash
# Builds the libFuzzer targets (clang, ASan + UBSan, build-fuzz/) and runs each for a fixed budget,
# seeded from the repository's own files (docs/mesh_formats.md "Tests"; docs/BENCHMARKS.md
# "Fuzzing" records the last runs).
#
#   bash scripts/fuzz.sh                          # every target, 10^7 executions each
#   FUZZ_RUNS=100000 bash scripts/fuzz.sh fuzz_read_obj
#   FUZZ_SECONDS=600 bash scripts/fuzz.sh         # a time budget instead of an execution count
#   (FUZZ_MAX_LEN overrides the largest input, 4096 bytes; 16384 for the scenario parser)
#
# Each target's corpus grows in build-fuzz/corpus/<target> (kept between runs), its log is
# build-fuzz/logs/<target>.log and a finding (crash, leak, timeout, out of memory) is written to
# build-fuzz/findings/<target>/. The script prints one line per target (executions, seconds, rate,
# corpus size, findings) and exits 1 when any target found something.
set -uo pipefail
cd "$(dirname "$0")/.."
dir=build-fuzz
all=(fuzz_read_msh fuzz_read_vtk fuzz_read_vtu fuzz_read_obj fuzz_read_mesh_file fuzz_parse_scenario)
targets=("$@")
((${#targets[@]})) || targets=("${all[@]}")
budget=(-runs="${FUZZ_RUNS:-10000000}")
[[ -n ${FUZZ_SECONDS:-} ]] && budget=(-max_total_time="$FUZZ_SECONDS")

if [[ ! -f $dir/build.ninja ]]; then
  cmake -S . -B "$dir" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_COMPILER=clang++ -DCMAKE_C_COMPILER=clang \
    -DISONEEDLE_BUILD_FUZZERS=ON -DISONEEDLE_BUILD_GPU=OFF -DISONEEDLE_BUILD_PYTHON=OFF -DISONEEDLE_BUILD_BENCH=OFF || exit 2
fi
cmake --build "$dir" --target "${targets[@]}" || exit 2

# The seeds of a target: the committed files of its kind.
seeds() {
  case $1 in
    fuzz_read_msh) ls tests/data/mesh/*.msh tests/data/sofa/*.msh tests/data/malformed/*.msh ;;
    fuzz_read_vtk) ls tests/data/mesh/*.vtk tests/data/sofa/*.vtk tests/data/malformed/*.vtk ;;
    fuzz_read_vtu) ls tests/data/mesh/*.vtu tests/data/malformed/*.vtu ;;
    fuzz_read_obj) ls tests/data/sofa/*.obj tests/data/malformed/*.obj ;;
    fuzz_read_mesh_file) ls tests/data/mesh/*.{msh,vtk,vtu} tests/data/malformed/* tests/data/sofa/liver.msh ;;
    fuzz_parse_scenario) ls scenarios/*.jsonc tests/data/scenarios/*.jsonc ;;
  esac
}

# fuzz_read_mesh_file reads its first byte as the extension choice (tests/fuzz/fuzz_read_mesh_file.cpp):
# a seed is prefixed with the byte that names its own extension.
extension_byte() {
  case ${1##*.} in msh) echo 0 ;; vtk) echo 1 ;; vtu) echo 2 ;; obj) echo 3 ;; *) echo 8 ;; esac
}

failed=0
printf '%-22s %12s %8s %9s %8s %s\n' target executions seconds "exec/s" corpus findings
for t in "${targets[@]}"; do
  corpus=$dir/corpus/$t findings=$dir/findings/$t log=$dir/logs/$t.log
  mkdir -p "$corpus" "$findings" "$dir/logs"
  if [[ -z $(ls -A "$corpus") ]]; then
    for f in $(seeds "$t"); do
      if [[ $t == fuzz_read_mesh_file ]]; then
        { printf "\\$(printf '%03o' "$(extension_byte "$f")")"; cat "$f"; } >"$corpus/seed_$(basename "$f")"
      else
        cp "$f" "$corpus/seed_$(basename "$f")"
      fi
    done
  fi
  # Inputs up to 4 KiB (16 KiB for scenarios, whose seeds are larger): the readers bound every count by
  # the bytes that remain, so small files reach the same checks ~30x faster than SOFA's 200 KB livers.
  max_len=4096
  [[ $t == fuzz_parse_scenario ]] && max_len=16384
  start=$(date +%s)
  "$dir/tests/fuzz/$t" "${budget[@]}" -max_len="${FUZZ_MAX_LEN:-$max_len}" -timeout=20 -rss_limit_mb=2560 -print_final_stats=1 \
    -artifact_prefix="$findings/" "$corpus" >"$log" 2>&1
  rc=$?
  seconds=$(($(date +%s) - start))
  runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -n 1)
  found=$(ls -A "$findings" | wc -l)
  ((rc == 0 && found == 0)) || failed=1
  printf '%-22s %12s %8s %9s %8s %s\n' "$t" "${runs:-?}" "$seconds" "$(( ${runs:-0} / (seconds > 0 ? seconds : 1) ))" \
    "$(ls -A "$corpus" | wc -l)" "$found$( ((rc == 0)) || echo " (exit $rc, see $log)")"
done
exit $failed
