#!/usr/bin/env bash
# Prepares build-device/ for the GPU machine (docs/gpu.md "Benchmark and the GPU machine") and prints the `run` command.
#
#   scripts/device_bench.sh            # configure + build Release, pack build-device/, print the command
#   scripts/device_bench.sh --local    # the same, then run the printed command here (lavapipe, minus dpkg)
#
# Environment:
#   ISONEEDLE_DEVICE_BUILD_DIR  object build tree (default build-device/_build, deleted afterwards;
#                               point it at an existing Release tree, e.g. build-gpubench, to reuse it)
#   ISONEEDLE_DEVICE_BASELINE   a git revision: also carry bench_compliance built at that revision (a
#                               git worktree) as bench_compliance_baseline, which device_run.sh's
#                               baseline stage runs with the bench stage's arguments (same call, same card)
#   ISONEEDLE_DEVICE_BASELINE_BUILD_DIR  its worktree (src/) and build tree (build/) (default
#                               build-device/_baseline, deleted afterwards; elsewhere kept and reused)
# The command it prints is `bash scripts/device_run.sh [stages]` (that script runs there; BENCH_SIZES,
# BENCH_ROWS, BENCH_REPEATS set bench_compliance's arguments).
#
# build-device/ then holds only payload.tar.gz (binaries: isoneedle, test_gpu_*, bench_compliance,
# stripped; the shared libraries a bare machine lacks; the Khronos validation layer, which the GPU
# tests enable; a copy of the C/C++ runtime in case the device's glibc is older) — the meshes come
# with the working tree. Everything carried stays under 64 MiB.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
DEV=build-device
BUILD=${ISONEEDLE_DEVICE_BUILD_DIR:-$DEV/_build}
LOCAL=0
[[ "${1:-}" == "--local" ]] && LOCAL=1

tests=()
for src in tests/gpu/test_*.cpp; do
  name=$(basename "$src" .cpp)
  tests+=("test_gpu_${name#test_}")
done

# (a) configure + build Release with the GPU tests and the benchmark.
cmake -S . -B "$BUILD" -G Ninja -DCMAKE_BUILD_TYPE=Release -DISONEEDLE_BUILD_TESTS=ON -DISONEEDLE_BUILD_BENCH=ON \
  -DISONEEDLE_BUILD_GPU=ON -DISONEEDLE_BUILD_PYTHON=OFF >/dev/null
cmake --build "$BUILD" --target isoneedle bench_compliance bench_factorization bench_step "${tests[@]}" -j"${JOBS:-2}"

# Pack: binaries, libraries, validation layer, runtime.
STAGE=$(mktemp -d)
trap 'rm -rf "$STAGE"' EXIT
mkdir -p "$STAGE/bin" "$STAGE/lib" "$STAGE/layer" "$STAGE/libc"
bins=("$BUILD/host/cli/isoneedle" "$BUILD/bench/bench_compliance" "$BUILD/bench/bench_factorization" "$BUILD/bench/bench_step")
[[ -x "${bins[0]}" ]] || bins[0]=$(find "$BUILD" -maxdepth 3 -type f -name isoneedle -perm -u+x | head -n1)
for t in "${tests[@]}"; do bins+=("$BUILD/tests/$t"); done
for b in "${bins[@]}"; do
  [[ -x "$b" ]] || { echo "device_bench.sh: missing binary $b" >&2; exit 1; }
  cp "$b" "$STAGE/bin/"
done
if [[ -n ${ISONEEDLE_DEVICE_BASELINE:-} ]]; then
  # The baseline's sources (a git worktree) and build live under BASE: kept and reused when BASE is
  # given and already holds that revision, deleted with build-device/ otherwise.
  rev=$(git rev-parse --verify "${ISONEEDLE_DEVICE_BASELINE}^{commit}")
  BASE=${ISONEEDLE_DEVICE_BASELINE_BUILD_DIR:-$DEV/_baseline}
  if [[ ! -d $BASE/src ]] || [[ $(git -C "$BASE/src" rev-parse HEAD 2>/dev/null) != "$rev" ]]; then
    [[ -d $BASE/src ]] && git worktree remove --force "$BASE/src"
    rm -rf "$BASE/build"
    mkdir -p "$BASE"
    git worktree add --detach "$BASE/src" "$rev" >/dev/null
  fi
  cmake -S "$BASE/src" -B "$BASE/build" -G Ninja -DCMAKE_BUILD_TYPE=Release -DISONEEDLE_BUILD_TESTS=OFF \
    -DISONEEDLE_BUILD_BENCH=ON -DISONEEDLE_BUILD_GPU=ON -DISONEEDLE_BUILD_PYTHON=OFF >/dev/null
  cmake --build "$BASE/build" --target bench_compliance -j"${JOBS:-2}"
  cp "$BASE/build/bench/bench_compliance" "$STAGE/bin/bench_compliance_baseline"
  [[ "$BASE" == "$DEV"/* ]] && git worktree remove --force "$BASE/src"
  printf '%s\n' "$rev" >"$STAGE/baseline.txt"
fi
strip "$STAGE"/bin/*
LAYER_SO=$(ldconfig -p | awk '/libVkLayer_khronos_validation.so/{print $NF; exit}')
LAYER_JSON=/usr/share/vulkan/explicit_layer.d/VkLayer_khronos_validation.json
cp -L "$LAYER_SO" "$STAGE/layer/"
strip --strip-unneeded "$STAGE/layer/libVkLayer_khronos_validation.so"
sed 's#"library_path": *"[^"]*"#"library_path": "./libVkLayer_khronos_validation.so"#' "$LAYER_JSON" >"$STAGE/layer/VkLayer_khronos_validation.json"
for b in "$STAGE"/bin/* "$STAGE/layer/libVkLayer_khronos_validation.so"; do
  ldd "$b" | awk '/=>/{print $3}' | grep -vE 'libc\.so|libm\.so|libstdc|libgcc_s|ld-linux|libvulkan' || true
done | sort -u | xargs -r -I{} cp -L {} "$STAGE/lib/"
for l in /lib64/ld-linux-x86-64.so.2 $(ldd "$STAGE/bin/bench_compliance" | awk '/libc\.so|libm\.so|libstdc|libgcc_s/{print $3}'); do
  cp -L "$l" "$STAGE/libc/"
done
rm -rf "$DEV"
mkdir -p "$DEV"
tar -C "$STAGE" -czf "$DEV/payload.tar.gz" bin lib layer libc $( [[ -f $STAGE/baseline.txt ]] && echo baseline.txt)
[[ "$BUILD" == "$DEV"/* ]] && rm -rf "$BUILD"  # (build trees inside build-device/: already gone)
raw=$(du -sb "$STAGE" | cut -f1)
packed=$(du -sb "$DEV" | cut -f1)
echo "build-device/: $(numfmt --to=iec "$packed") carried ($(numfmt --to=iec "$raw") unpacked)"
if ((packed > 64 * 1024 * 1024)); then echo "device_bench.sh: build-device/ exceeds 64 MiB" >&2; exit 1; fi

# (b) the command for `run` (carry: [".gl", "build-device"]): scripts/device_run.sh, with its stages.
CMD='bash scripts/device_run.sh'
echo
echo "run with carry [\".gl\", \"build-device\"]: $CMD [probe] [tests] [bench] [baseline] [factor] [step] [runs] [study] [peers]"
printf '%s\n' "$CMD" >"$DEV/command.txt"
# The tests open data files through the source path compiled into them (ISONEEDLE_SOURCE_DIR).
printf '%s\n' "$ROOT" >"$DEV/source_dir.txt"
if ((LOCAL)); then OUT=${OUT:-/tmp/device_local} $CMD; fi
