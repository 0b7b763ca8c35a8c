#pragma once
/// One thread budget for a simulation: how many threads OpenBLAS, the objects' free motions and
/// each tissue's element forces may use, chosen together from the CPUs this process may run on so
/// that, with the background factorizations, they never oversubscribe them (docs/threads.md).
#include <filesystem>
#include <string>
#include <string_view>

namespace isoneedle::host {

struct Scenario;

/// The threads of one simulation. Every count is ≥ 1.
struct ThreadBudget {
  int cpus = 1;         ///< CPUs this budget shares out (available_cpus(), or a study run's share)
  int workers = 0;      ///< background factorizations (one thread each: the `async` / `ahead` tissues)
  int blas = 1;         ///< OpenBLAS's team, process-wide (CHOLMOD's supernodal kernels)
  int free_motion = 1;  ///< objects whose free motions run at once (1: in order on the stepping thread)
  int assembly = 1;     ///< threads per tissue for its element forces (and, `sync`, its stiffness)
  /// The skin's factor made between steps (FactorUpdateMode::ahead, a worker thread of its own)
  /// rather than in the step: under `ahead`, and under `async` unless the tissues' workers take
  /// every CPU (docs/threads.md).
  bool skin_ahead = false;
  /// Where `blas` came from: "scenario", "OPENBLAS_NUM_THREADS" (the user's environment, kept),
  /// or "automatic".
  std::string blas_source = "automatic";
};

/// CPUs this process may run on: its affinity mask (sched_getaffinity; taskset, cgroup cpusets),
/// else std::thread::hardware_concurrency(), and no more than its cgroup's CPU bandwidth limit
/// allows (cgroup_cpu_limit()); at least 1.
int available_cpus();

/// The CPUs that a cgroup CPU bandwidth limit allows this process (a container's `--cpus`, a
/// Kubernetes CPU limit, systemd's CPUQuota): ceil(quota / period) of the tightest limit on the
/// path of its cgroup, from that cgroup up to the root. `self_cgroup` is the text of
/// /proc/self/cgroup and `cgroup_root` the cgroup file system (/sys/fs/cgroup): cgroup v2's
/// cpu.max ("max 100000" or "<quota> <period>"), else v1's cpu.cfs_quota_us and
/// cpu.cfs_period_us under the cpu controller's directory. 0 where no limit is set or none can be
/// read (each file is read to at most 64 bytes). The affinity mask does not show such a limit, and
/// threads counted from it would oversubscribe the quota, which stalls them all.
int cgroup_cpu_limit(const std::filesystem::path& cgroup_root, std::string_view self_cgroup);

/// The budget of `scenario` on `cpus` CPUs. A field the scenario sets (> 0: "blas_threads",
/// "free_motion_threads", "assembly_threads") is kept as it is; an automatic one (0) is chosen:
/// - blas: 1. The supernodes of these meshes are small, OpenBLAS's team spins while it waits, and
///   on a shared machine a spinning team collapses the step (docs/threads.md). An
///   OPENBLAS_NUM_THREADS (or GOTO_NUM_THREADS, OMP_NUM_THREADS) in the environment is the user's
///   choice and is kept.
/// - workers: the `async` / `ahead` tissues; they take their CPUs first.
/// - skin_ahead: see ThreadBudget.
/// - free_motion: with at least 4 CPUs left, min(objects, 3) (the needle and the skin beside the
///   largest tissue); else 1.
/// - assembly: `sync`: 1 (the step is the factorization's; results stay those of one thread);
///   `async`, `ahead`: the CPUs left beside the workers and the other free motions, at most 8.
ThreadBudget thread_budget(const Scenario& scenario, int cpus);

/// Applies the budget's BLAS team (set_blas_threads) unless it came from the environment; returns
/// the previous count (−1 when the BLAS is not OpenBLAS or nothing changed).
int apply_blas_threads(const ThreadBudget& budget);

}  // namespace isoneedle::host
