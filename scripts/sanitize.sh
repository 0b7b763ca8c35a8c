#!/usr/bin/env bash
# Builds the library and its C++ test suite with a sanitizer and runs the suite under it
# (docs/BENCHMARKS.md "Sanitizer runs" records the results).
#
#   bash scripts/sanitize.sh address   # AddressSanitizer + UndefinedBehaviorSanitizer, build-asan/
#   bash scripts/sanitize.sh thread    # ThreadSanitizer, build-tsan/, the threaded suites only
#   SANITIZE_ALL=1 bash scripts/sanitize.sh address   # every C++ test, the GPU ones on lavapipe
#
# Extra arguments go to ctest (e.g. -R AsyncFactor). The Python module, the benchmarks and the
# package test are left out (a sanitized extension needs a sanitized interpreter). By default the
# address run builds core, host and the suites that exercise the step, its controller, the
# factorization, the inputs and the outputs (a sanitized build of everything takes hours on two
# cores); SANITIZE_ALL=1 adds the rest and the GPU tests, on lavapipe, whose own (Mesa, LLVM)
# allocations LeakSanitizer suppresses (scripts/sanitizer_suppressions/lsan.txt).
set -euo pipefail
cd "$(dirname "$0")/.."
kind=${1:-address}
shift || true
case $kind in
  address)
    dir=build-asan
    flags="-fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer"
    gpu=OFF
    targets=(--target $(cd tests && ls core/test_*.cpp | sed 's#core/test_#test_core_#; s#\.cpp##')
             test_host_insertion_simulation test_host_inverse_control test_host_fault_injection test_host_cholmod_factorization
             test_host_cpu_compliance_backend test_host_async_factor_update test_host_control_loop test_host_direct_inverse
             test_host_scenario test_host_input_files test_host_mesh_reader test_host_mesh_malformed test_host_insertion_run)
    tests=()
    if [[ ${SANITIZE_ALL:-0} == 1 ]]; then gpu=ON; targets=(); tests=(-LE "python|package"); fi ;;
  thread)
    dir=build-tsan
    flags="-fsanitize=thread"
    gpu=OFF
    # The suites that start threads: the asynchronous factorization, the worker pools, the
    # parallel free motion and assembly, studies with several jobs, the control loop.
    targets=(--target test_host_async_factor_update test_host_worker_pool test_host_determinism test_core_parallel_assembly
             test_host_realtime test_host_study test_host_control_loop)
    tests=() ;;
  *) echo "usage: $0 address|thread [ctest args]" >&2; exit 2 ;;
esac
cmake -S . -B "$dir" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O1 -g -DNDEBUG" \
  -DISONEEDLE_BUILD_PYTHON=OFF -DISONEEDLE_BUILD_BENCH=OFF -DISONEEDLE_BUILD_GPU=$gpu \
  -DCMAKE_C_FLAGS="$flags" -DCMAKE_CXX_FLAGS="$flags" -DCMAKE_EXE_LINKER_FLAGS="$flags" -DCMAKE_SHARED_LINKER_FLAGS="$flags"
cmake --build "$dir" -j"$(nproc)" "${targets[@]}"
export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1:abort_on_error=1:strict_string_checks=1}
export LSAN_OPTIONS=${LSAN_OPTIONS:-suppressions=$PWD/scripts/sanitizer_suppressions/lsan.txt:print_suppressions=0}
export UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}
export TSAN_OPTIONS=${TSAN_OPTIONS:-halt_on_error=1:second_deadlock_stack=1:suppressions=$PWD/scripts/sanitizer_suppressions/tsan.txt:print_suppressions=1}
if ((${#targets[@]} == 0)); then
  ctest --test-dir "$dir" --output-on-failure -j"$(nproc)" --timeout 1800 "${tests[@]}" "$@"
  exit
fi
# A partial build: run the built test executables themselves (ctest would list the absent ones as
# failures), one after the other, with the suite's environment.
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1
failed=()
for t in "${targets[@]:1}"; do
  log=$dir/$t.log
  if "$dir/tests/$t" --gtest_brief=1 "$@" >"$log" 2>&1; then
    echo "$t: $(grep -E '^\[  PASSED  \]' "$log")"
  else
    echo "$t: FAILED (log: $log)"; tail -n 40 "$log"; failed+=("$t")
  fi
done
((${#failed[@]} == 0)) || { echo "sanitize.sh: ${#failed[@]} suite(s) failed: ${failed[*]}" >&2; exit 1; }
echo "sanitize.sh: every suite passed under $kind"
