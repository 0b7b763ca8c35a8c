#!/usr/bin/env bash
# Runs on the GPU machine (docs/gpu.md "Benchmark and the GPU machine"), in the repository root of the carried working tree,
# with build-device/ (scripts/device_bench.sh) and .gl/ carried:
#
#   bash scripts/device_run.sh [probe] [tests] [bench] [sweep] [baseline] [factor] [step] [runs] [study] [experiments] [peers] [cpus]
#   (default: all but baseline, experiments and peers)
#
# Stages write under $OUT (device.txt, tests.txt, bench_compliance.json, bench_table.txt,
# bench_factorization.json, runs.txt, results.tar.gz) and print a short table last. Only a few
# files come back, so the run folders go into results.tar.gz.
#
# peers (docs/BENCHMARKS.md "GPU against NVIDIA's libraries"): bench_compliance --export with
# BENCH_SIZES (default 500,1000,2000,5000,10000), BENCH_ROWS (default 20,26,100,300: 26 = the
# scenario's <= 16 constraint rows + 10 objective rows), BENCH_REPEATS and BENCH_ARGS (solve options), then
# bench/peers/cusparse_compliance.py with the machine's python3 (CuPy; PyTorch for cuDSS) on the
# exported cases (PEERS_REPEATS timed calls, default 20). Writes peers.json, peers_table.txt and
# peers_bench.json (the bench's own JSON of that run); the exported matrices stay on the machine.
set -uo pipefail
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
B=$PWD/build-device
T=/tmp/r
mkdir -p "$T"
stages=("$@")
((${#stages[@]})) || stages=(probe tests bench factor step runs study)

# The bare device lacks the Vulkan loader: unpack the carried packages (not where it is installed).
if ! ldconfig -p | grep -q libvulkan.so.1; then
  for f in .gl/*.deb; do dpkg -x "$f" /; done
  ldconfig
fi
# The machine's own library path, for its python3 (CuPy, PyTorch) in the peers stage.
HOST_LD_LIBRARY_PATH=${LD_LIBRARY_PATH-}
export LD_LIBRARY_PATH=$B/lib VK_LAYER_PATH=$B/layer
# NVIDIA's libnvidia-tls needs static TLS that the carried libraries (OpenBLAS, libgomp) leave too
# small once loaded: "cannot allocate memory in static TLS block" at vkCreateInstance otherwise.
export GLIBC_TUNABLES=${GLIBC_TUNABLES:-glibc.rtld.optional_static_tls=16384}
# The tests find data/ through the source path they were built in: point it here.
if [[ -f $B/source_dir.txt ]]; then
  src=$(cat "$B/source_dir.txt")
  [[ -e $src || $src == "$PWD" ]] || { mkdir -p "$(dirname "$src")" && ln -s "$PWD" "$src"; }
fi
[[ -x $B/bin/isoneedle ]] || tar -xzf "$B/payload.tar.gz" -C "$B"
X=()
"$B/bin/isoneedle" --help >/dev/null 2>&1 || X=("$B/libc/ld-linux-x86-64.so.2" --library-path "$B/lib:$B/libc")
I=$B/bin/isoneedle
"${X[@]}" "$I" info >"$T/info.txt" 2>&1
no_vulkan() { grep -q "Vulkan: no device" "$T/info.txt"; }
# try_icd FILE: the probe with that ICD file; without a device, the loader's reason joins device.txt.
try_icd() {
  export VK_DRIVER_FILES=$1
  "${X[@]}" "$I" info >"$T/info.txt" 2>&1
  no_vulkan && VK_LOADER_DEBUG=error "${X[@]}" "$I" info 2>&1 | head -n 20 >>"$T/info.txt"
  ! no_vulkan
}
# NVIDIA's ICD: where the machine has it; its driver libraries may sit outside the carried path.
if no_vulkan; then
  for d in /usr/local/nvidia/lib64 /usr/local/nvidia/lib; do [[ -d $d ]] && LD_LIBRARY_PATH=$LD_LIBRARY_PATH:$d; done
  for N in /usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json /usr/share/vulkan/icd.d/nvidia_icd.json /etc/vulkan/icd.d/nvidia_icd.json; do
    [[ -f $N ]] && try_icd "$N" && break
  done
fi
# The same driver through its EGL library: the GLX entry fails on some headless hosts.
if no_vulkan; then
  for d in ${LD_LIBRARY_PATH//:/ } /usr/lib/x86_64-linux-gnu; do
    [[ -e $d/libEGL_nvidia.so.0 ]] || continue
    printf '{"file_format_version": "1.0.1", "ICD": {"library_path": "%s", "api_version": "1.3.239"}}\n' \
      "$d/libEGL_nvidia.so.0" >"$T/nvidia_egl_icd.json"
    try_icd "$T/nvidia_egl_icd.json" && break
  done
fi

# run_bench BINARY JSON TABLE [ARGS...]: bench_compliance (or the baseline's) with BENCH_SIZES, BENCH_ROWS
# and BENCH_REPEATS, writing JSON.json and TABLE.txt (paths without the suffix; within BENCH_TIMEOUT
# seconds where set); returns its exit code.
run_bench() {
  local bin=$1 json=$2 table=$3
  shift 3
  timeout "${BENCH_TIMEOUT:-0}" "${X[@]}" "$B/bin/$bin" --meshes data/meshes --sizes "${BENCH_SIZES:-500,1000,2000,5000,10000}" \
    --rows "${BENCH_ROWS:-20,100,300}" --repeats "${BENCH_REPEATS:-10}" "$@" --out "$json.json" >"$table.txt" 2>&1
}

for stage in "${stages[@]}"; do
  case $stage in
    probe)
      { cat "$T/info.txt"; if [[ -d $B/vkprobe ]]; then (cd "$B/vkprobe" && "${X[@]}" ./probe); fi
        nvidia-smi --query-gpu=name,memory.total,clocks.max.sm --format=csv; nproc
        # The CPU bandwidth limit the thread budget honours (docs/threads.md).
        echo "cgroup:"; cat /proc/self/cgroup; cat /sys/fs/cgroup/cpu.max /sys/fs/cgroup/cpu/cpu.cfs_quota_us \
          /sys/fs/cgroup/cpu,cpuacct/cpu.cfs_quota_us 2>/dev/null; } >"$OUT/device.txt" 2>&1
      tail -n 25 "$OUT/device.txt" ;;
    tests)
      # GPU_TESTS: the test binaries to run, space-separated, in that order (default: all); GTEST_ARGS
      # replaces --gtest_brief=1 (e.g. --gtest_repeat=20), TEST_VALIDATION=0 turns the validation layer off.
      bins=("$B"/bin/test_gpu_*)
      if [[ -n ${GPU_TESTS:-} ]]; then bins=(); for n in $GPU_TESTS; do bins+=("$B/bin/$n"); done; fi
      for t in "${bins[@]}"; do
        n=$(basename "$t")
        ISONEEDLE_VK_VALIDATION=${TEST_VALIDATION:-1} "${X[@]}" "$t" ${GTEST_ARGS:---gtest_brief=1} >"$T/$n.txt" 2>&1
        r=$?
        echo "$n rc=$r $(grep -E "PASSED|FAILED" "$T/$n.txt" | tr "\n" " ")" | tee -a "$OUT/tests.txt"
        [[ $r == 0 ]] || tail -n 30 "$T/$n.txt" | tee -a "$OUT/tests.txt"
      done ;;
    bench)
      # BENCH_ARGS: more bench_compliance options (e.g. "--task-columns 16", "--column-order given",
      # "--solve-workgroup 256"); BENCH_TAG: a suffix for its files (bench_compliance_<tag>.json).
      tc=${BENCH_TAG:+_$BENCH_TAG}
      # shellcheck disable=SC2086  # BENCH_ARGS is a list of options
      run_bench bench_compliance "$OUT/bench_compliance$tc" "$OUT/bench_table$tc" ${BENCH_ARGS:-}
      echo "bench rc=$?"
      cat "$OUT/bench_table$tc.txt" ;;
    sweep)
      # BENCH_VARIANTS: "name=options;name=options;…" (e.g. "plain=;u4=--unroll 4;lt=--level-times"), one
      # bench_compliance run per variant with BENCH_SIZES and BENCH_ROWS (SWEEP_TIMEOUT s each, default
      # 150), then bench/solve_table.py's table of their solve times (sweep_table.txt); the variants'
      # JSON files come back as sweep.tar.gz (only a few files come back from a call).
      IFS=';' read -ra variants <<<"${BENCH_VARIANTS:-default=}"
      rm -rf "$T/sweep" && mkdir -p "$T/sweep"  # an earlier sweep's runs must not join this table
      jsons=()
      for v in "${variants[@]}"; do
        n=${v%%=*}
        [[ $n =~ ^[A-Za-z0-9_]+$ ]] || { echo "sweep: variant name '$n' (letters, digits, _)" >&2; continue; }
        # shellcheck disable=SC2086  # the variant's options are a list
        BENCH_TIMEOUT=${SWEEP_TIMEOUT:-150} run_bench bench_compliance "$T/sweep/bench_compliance_$n" "$T/sweep/$n" ${v#*=}
        echo "sweep $n rc=$? $(date +%T)"
        [[ -f $T/sweep/bench_compliance_$n.json ]] && jsons+=("$T/sweep/bench_compliance_$n.json")
      done
      ((${#jsons[@]})) && python3 bench/solve_table.py "${jsons[@]}" | tee "$OUT/sweep_table.txt"
      (cd "$T" && tar -czf "$OUT/sweep.tar.gz" sweep) ;;
    baseline)
      # bench_compliance of the baseline revision (device_bench.sh, ISONEEDLE_DEVICE_BASELINE), with
      # the bench stage's arguments: run it in the same call as `bench` or `peers` (same card).
      [[ -x $B/bin/bench_compliance_baseline ]] || { echo "baseline: no bench_compliance_baseline in build-device/" >&2; continue; }
      run_bench bench_compliance_baseline "$OUT/bench_baseline" "$OUT/bench_baseline_table"
      r=$?
      echo "baseline $(cat "$B/baseline.txt" 2>/dev/null) rc=$r"
      cat "$OUT/bench_baseline_table.txt" ;;
    factor)
      "${X[@]}" "$B/bin/bench_factorization" scenarios/liver_timing_500.jsonc \
        scenarios/liver_timing_1000.jsonc scenarios/liver_timing_2000.jsonc scenarios/liver_timing_5000.jsonc \
        --repeats 20 --out "$OUT/bench_factorization.json" 2>&1 | tee "$OUT/factor_table.txt" ;;
    step)
      # bench_step (docs/BENCHMARKS.md "The real-time step"): STEP_SIZES, STEP_BACKENDS, STEP_MODES,
      # STEP_IDLE_MS, STEP_ASSEMBLY (assembly threads; 0 = the thread budget's, docs/threads.md).
      backends=${STEP_BACKENDS:-cpu,vulkan,auto}
      if no_vulkan && [[ -z ${STEP_BACKENDS:-} ]]; then
        backends=cpu
        echo "step: no Vulkan device on this machine (the probe stage's device.txt says why), the CPU backend only" | tee -a "$OUT/step_table.txt"
      fi
      for n in ${STEP_SIZES:-500 1000 2000}; do
        "${X[@]}" "$B/bin/bench_step" "scenarios/liver_timing_$n.jsonc" --modes "${STEP_MODES:-sync,async}" \
          --backends "$backends" --idle-ms "${STEP_IDLE_MS:-0}" --assembly-threads "${STEP_ASSEMBLY:-0}" \
          --out "$OUT/bench_step_${n}_idle${STEP_IDLE_MS:-0}_asm${STEP_ASSEMBLY:-0}.json" 2>"$T/step_$n.err" | tee -a "$OUT/step_table.txt"
        tail -n 3 "$T/step_$n.err"
      done ;;
    runs)
      for b in checked cpu vulkan; do
        "${X[@]}" "$I" run scenarios/liver_straight.jsonc --method iso --backend $b --duration 5 --out "$T/liver_$b" \
          >"$T/run_$b.txt" 2>&1
        echo "run $b rc=$?"
        tail -n 4 "$T/run_$b.txt"
        cp "$T/liver_$b/summary.json" "$T/summary_$b.json"
      done 2>&1 | tee -a "$OUT/runs.txt" ;;
    study)
      for b in cpu vulkan; do
        "${X[@]}" "$I" study scenarios/liver_timing_500.jsonc scenarios/liver_timing_1000.jsonc \
          scenarios/liver_timing_2000.jsonc --methods iso,virtual --jobs 1 --backend $b --no-plots \
          --out "$T/timing_$b" >"$T/study_$b.txt" 2>&1
        echo "study $b rc=$?"
        tail -n 6 "$T/study_$b.txt"
      done 2>&1 | tee -a "$OUT/runs.txt" ;;
    peers)
      rm -rf "$T/peers"  # cases of an earlier run on this machine must not join this run's table
      "${X[@]}" "$B/bin/bench_compliance" --meshes data/meshes --sizes "${BENCH_SIZES:-500,1000,2000,5000,10000}" \
        --rows "${BENCH_ROWS:-20,26,100,300}" --repeats "${BENCH_REPEATS:-10}" ${BENCH_ARGS:-} --export "$T/peers" \
        --out "$OUT/peers_bench.json" >"$T/peers_bench.txt" 2>&1
      echo "peers bench rc=$?"
      tail -n 30 "$T/peers_bench.txt"
      # The carried libraries are for our binaries only: python3 runs with the machine's own.
      LD_LIBRARY_PATH=$HOST_LD_LIBRARY_PATH python3 bench/peers/cusparse_compliance.py "$T/peers" \
        --repeats "${PEERS_REPEATS:-20}" --out "$OUT/peers.json" 2>&1 | tee "$OUT/peers_table.txt"
      echo "peers rc=${PIPESTATUS[0]}" ;;
    experiments)
      # The paper's experiments on the machine's cores (scripts/run_experiments.sh): EXP_STAGES (default
      # "liver"), EXP_TRIALS (default 50), EXP_JOBS (default: the cores), EXP_DEADLINE (s from the
      # stage's start, default 3000: a stage still running then is stopped, so that what finished comes
      # back), COMPARE_GEL (run_experiments.sh's). One stage at a time; each study folder that finished
      # comes back as <study>.tar.xz at once: summary.json, the aggregate CSVs, command.txt and every
      # run's steps.csv reduced to the columns docs/RESULTS.md reads. Plot here afterwards
      # (python3 -m isoneedle.plot).
      printf '#!/bin/bash\nexec %s "%s" "$@"\n' "${X[*]}" "$I" >"$T/isoneedle" && chmod +x "$T/isoneedle"
      start=$SECONDS
      for exp_stage in ${EXP_STAGES:-liver}; do
        left=$(( ${EXP_DEADLINE:-3000} - (SECONDS - start) ))
        ((left > 10)) || { echo "experiments: no time left for $exp_stage"; break; }
        JOBS=${EXP_JOBS:-$(nproc)} STAGES=$exp_stage PLOTS=0 timeout "$left" \
          bash scripts/run_experiments.sh "$T/isoneedle" "$T/exp" "${EXP_TRIALS:-50}" >"$T/exp_$exp_stage.txt" 2>&1
        echo "experiments: $exp_stage rc=$? after $((SECONDS - start)) s" | tee -a "$OUT/experiments.txt"
        tail -n 3 "$T/exp_$exp_stage.txt" >>"$OUT/experiments.txt"
        for d in "$T"/exp/*/; do
          n=$(basename "$d")
          [[ -f $d/summary.json && ! -f $OUT/$n.tar.xz ]] || continue
          python3 - "$d" <<'PY'
import csv, glob, os, sys
keep = ["time_s", "distance_mm", "angle_rad", "rcm_mm", "mean_von_mises_Pa", "constraints", "command_dx_m", "command_dy_m",
        "command_dz_m", "command_rx_rad", "command_ry_rad", "command_rz_rad", "command_saturated"]
for path in glob.glob(os.path.join(sys.argv[1], "runs", "*", "*", "trial_*", "steps.csv")):
    rows = list(csv.DictReader(open(path)))
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keep, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
PY
          (cd "$T/exp" && tar -cJf "$OUT/$n.tar.xz" --exclude=vtu "$n")
        done
      done
      ls -la "$OUT" ;;
    cpus)
      # What the machine's CPUs give one study run against several at once (the host's quota, its
      # cpuset, the thread budget of a run): liver_500, iso, CPUS_DURATION s (default 4), alone and
      # CPUS_PARALLEL (default "4 16") runs at a time, each run's wall time in cpus.txt.
      { echo "nproc $(nproc); cpu.max $(cat /sys/fs/cgroup/cpu.max 2>/dev/null); cpuset $(cat /sys/fs/cgroup/cpuset.cpus.effective 2>/dev/null)"
        grep -m1 "model name" /proc/cpuinfo; uptime
        for p in 1 ${CPUS_PARALLEL:-4 16}; do
          s0=$(date +%s%N)
          for ((k = 0; k < p; ++k)); do
            ( t0=$(date +%s%N); "${X[@]}" "$I" run scenarios/liver_500.jsonc --method iso --duration "${CPUS_DURATION:-4}" \
                --no-view --out "$T/cpus_${p}_$k" >"$T/cpus_${p}_$k.txt" 2>&1
              echo "  parallel $p run $k rc=$? $((($(date +%s%N) - t0) / 1000000)) ms" ) &
          done
          wait
          echo "parallel $p: $((($(date +%s%N) - s0) / 1000000)) ms in all"
        done
        # One study, its runs in worker processes against threads of one process (docs/studies.md
        # "Parallel runs"): 2 x nproc trials, one job per core.
        for w in processes threads; do
          s0=$(date +%s%N)
          "${X[@]}" "$I" study scenarios/liver_500.jsonc --methods iso --trials $((2 * $(nproc))) --jobs 0 --workers $w \
            --duration "${CPUS_DURATION:-4}" --no-plots --out "$T/cpus_study_$w" >"$T/cpus_study_$w.txt" 2>&1
          echo "study --workers $w rc=$? $((($(date +%s%N) - s0) / 1000000)) ms; $(grep -o 'end step.*' "$T/cpus_study_$w.txt")"
        done; } 2>&1 | tee "$OUT/cpus.txt" ;;
    *) echo "device_run.sh: unknown stage '$stage' (probe tests bench sweep baseline factor step runs study experiments peers cpus)" >&2; exit 2 ;;
  esac
done
(cd "$T" && tar -czf "$OUT/results.tar.gz" --ignore-failed-read timing_cpu timing_vulkan summary_*.json 2>/dev/null)
exit 0
