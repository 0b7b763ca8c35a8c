#!/usr/bin/env bash
# Prepares build-device/ for the GPU machine (../shared/DEVICE.md) and prints the `run` command.
#
#   scripts/device_bench.sh            # configure + build Release, pack build-device/, print the command
#   scripts/device_bench.sh --local    # the same, then run the printed command here (lavapipe, minus dpkg)
#
# Environment:
#   ISONEEDLE_DEVICE_BUILD_DIR  object build tree (default build-device/_build, deleted afterwards;
#                               point it at an existing Release tree, e.g. build-gpubench, to reuse it)
#   BENCH_SIZES / BENCH_ROWS / BENCH_REPEATS   benchmark arguments of the printed command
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
SIZES=${BENCH_SIZES:-500,1000,2000,5000,10000}
ROWS=${BENCH_ROWS:-20,100,300}
REPEATS=${BENCH_REPEATS:-10}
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
cmake --build "$BUILD" --target isoneedle bench_compliance "${tests[@]}" -j"${JOBS:-2}"

# Pack: binaries, libraries, validation layer, runtime.
STAGE=$(mktemp -d)
trap 'rm -rf "$STAGE"' EXIT
mkdir -p "$STAGE/bin" "$STAGE/lib" "$STAGE/layer" "$STAGE/libc"
bins=("$BUILD/host/cli/isoneedle" "$BUILD/bench/bench_compliance")
[[ -x "${bins[0]}" ]] || bins[0]=$(find "$BUILD" -maxdepth 3 -type f -name isoneedle -perm -u+x | head -n1)
for t in "${tests[@]}"; do bins+=("$BUILD/tests/$t"); done
for b in "${bins[@]}"; do
  [[ -x "$b" ]] || { echo "device_bench.sh: missing binary $b" >&2; exit 1; }
  cp "$b" "$STAGE/bin/"
done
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
tar -C "$STAGE" -czf "$DEV/payload.tar.gz" bin lib layer libc
[[ "$BUILD" == "$DEV"/* ]] && rm -rf "$BUILD"  # (build tree inside build-device/: already gone)
raw=$(du -sb "$STAGE" | cut -f1)
packed=$(du -sb "$DEV" | cut -f1)
echo "build-device/: $(numfmt --to=iec "$packed") carried ($(numfmt --to=iec "$raw") unpacked)"
if ((packed > 64 * 1024 * 1024)); then echo "device_bench.sh: build-device/ exceeds 64 MiB" >&2; exit 1; fi

# (b) the command for `run` (carry: [".gl", "build-device"]): device info + probe (if
# build-device/vkprobe exists: ../shared/tools/vkprobe/build.sh, minus its lib/), the GPU tests with
# validation, bench_compliance, `isoneedle run` of the liver scenario with checked/cpu/vulkan
# backends, and the end-of-insertion timing study (experiment 3) with cpu and vulkan. Only the
# few files under $OUT come back: results.tar.gz holds the study folders and run summaries.
CMD='for f in .gl/*.deb; do dpkg -x $f /; done; ldconfig; export LD_LIBRARY_PATH=$PWD/build-device/lib OPENBLAS_NUM_THREADS=4; B=$PWD/build-device; T=/tmp/r; mkdir -p $T; tar -xzf $B/payload.tar.gz -C $B; export VK_LAYER_PATH=$B/layer; X=; $B/bin/isoneedle --help >/dev/null 2>&1 || X="$B/libc/ld-linux-x86-64.so.2 --library-path $B/lib:$B/libc"; I=$B/bin/isoneedle; $X $I info >$T/info.txt 2>&1; N=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json; [ -f $N ] && ! grep -qi nvidia $T/info.txt && { export VK_DRIVER_FILES=$N; $X $I info >$T/info.txt 2>&1; }; (cat $T/info.txt; cd $B/vkprobe && LD_LIBRARY_PATH=$B/lib $X ./probe; nvidia-smi --query-gpu=name,memory.total,clocks.max.sm --format=csv) >$OUT/device.txt 2>&1; tail -n 25 $OUT/device.txt; for t in $B/bin/test_gpu_*; do n=$(basename $t); ISONEEDLE_VK_VALIDATION=1 $X $t --gtest_brief=1 >$T/$n.txt 2>&1; r=$?; echo "$n rc=$r $(grep -E "PASSED|FAILED" $T/$n.txt | tr "\n" " ")" | tee -a $OUT/tests.txt; [ $r = 0 ] || tail -n 30 $T/$n.txt | tee -a $OUT/tests.txt; done; $X $B/bin/bench_compliance --meshes data/meshes --sizes '"$SIZES"' --rows '"$ROWS"' --repeats '"$REPEATS"' --out $OUT/bench_compliance.json >$OUT/bench_table.txt 2>&1; echo "bench rc=$?"; for b in checked cpu vulkan; do $X $I run scenarios/liver_straight.jsonc --method iso --backend $b --duration 5 --out $T/liver_$b >$T/run_$b.txt 2>&1; echo "run $b rc=$?"; tail -n 4 $T/run_$b.txt; cp $T/liver_$b/summary.json $T/summary_$b.json; done 2>&1 | tee $OUT/runs.txt; for b in cpu vulkan; do $X $I study scenarios/liver_timing_500.jsonc scenarios/liver_timing_1000.jsonc scenarios/liver_timing_2000.jsonc --methods iso,virtual --jobs 1 --backend $b --no-plots --out $T/timing_$b >$T/study_$b.txt 2>&1; echo "study $b rc=$?"; tail -n 6 $T/study_$b.txt; done 2>&1 | tee -a $OUT/runs.txt; tar -czf $OUT/results.tar.gz -C $T timing_cpu timing_vulkan summary_checked.json summary_cpu.json summary_vulkan.json; cat $OUT/bench_table.txt'
echo
echo "run with carry [\".gl\", \"build-device\"] (${#CMD} characters):"
echo "$CMD"
printf '%s\n' "$CMD" >"$DEV/command.txt"

if ((LOCAL)); then
  # The same command here: no dpkg/ldconfig (the loader is installed), lavapipe, $OUT a temp folder.
  LOCAL_CMD=${CMD#*ldconfig; }
  OUT=$(mktemp -d) ISONEEDLE_VK_DEVICE=${ISONEEDLE_VK_DEVICE:-llvmpipe} bash -c "$LOCAL_CMD"
  # Leave build-device/ packed as it is carried (the command unpacks into it).
  rm -rf "$DEV"/bin "$DEV"/lib "$DEV"/layer "$DEV"/libc
fi
