#pragma once
/// The knobs of the Vulkan compliance backend: where L lives, how the solve is cut into tasks and
/// scheduled. The defaults are the measured best (docs/BENCHMARKS.md); the others exist for the
/// benchmarks' sweeps and for the tests of each path. Every choice gives the same W to the bit.
#include <cstddef>
#include <cstdint>

#include "isoneedle/core/compliance_plan.hpp"

namespace isoneedle::gpu {

/// Where the factor L lives on the device.
enum class StagingMode {
  automatic,  ///< discrete GPUs: device-only memory filled by copies from mapped staging; else mapped
  always,     ///< device-only memory + staging copies on every device (tests the copy path)
};

/// Which rows of [H; H_O] share a column chunk of the solve (core/compliance_plan.hpp).
using isoneedle::SolveColumnOrder;

/// How the solve's levels reach the device (docs/gpu.md "One dispatch for all levels"). Both give
/// the same W to the bit.
enum class SolveSchedule {
  automatic,  ///< dataflow on a GPU; levels on a CPU device (lavapipe), where the waiting workgroups
              ///< would take the few threads from the tasks they wait for, and with time_levels
  levels,     ///< one dispatch per level, a pipeline barrier between levels
  dataflow,   ///< every level in one dispatch: a task waits, on counters in device memory, only for
              ///< the tasks that write the rows it reads, so no level's slow task holds up the whole
              ///< next level and no barrier drains the device (1.2–1.3× on an H200)
};

/// Tuning of the kernels. Workgroup sizes reach the shaders as specialization constants and are
/// clamped to the device limits; nothing depends on the subgroup size.
struct VulkanBackendOptions {
  /// Invocations per task of the solve and of the partitioned-inverse pass (one per panel row);
  /// also the widest panel (supernode slice) of L. At most 256 (and the device's limit): wider
  /// requests are clamped (docs/gpu.md "Errors and limits").
  std::uint32_t solve_workgroup_size = 128;
  /// Columns of [Hᵀ H_Oᵀ] per solve task (1–32, and as many as the device's shared memory holds
  /// for a panel and solve_parts): each panel of L is read once per chunk of this many columns;
  /// each invocation keeps as many sums in registers. Fewer columns give each level more, shorter
  /// tasks: on an H200, with the other defaults, 2 columns solve 1.2–1.6× faster than 5 at m = 26
  /// and 100, and 1 column is faster at m = 26 only (docs/BENCHMARKS.md "The sweep").
  std::uint32_t solve_task_columns = 2;
  /// Invocations per row of a solve task (1–32, and as many as the device's workgroup holds: it is
  /// solve_task_rows × parts invocations, so 128 rows take at most 8 on a 1024-invocation device and
  /// 32 rows up to 32): each takes every parts-th column of the panel, so a row's serial chain of
  /// loads of Q is that many times shorter (docs/gpu.md "Device, per compute()").
  std::uint32_t solve_parts = 8;
  /// Rows per solve task (1 to the widest panel): a panel's rows, and an update's rows in one target
  /// panel, are cut into blocks of this many, each its own task, so one panel's work spreads over
  /// more multiprocessors (docs/gpu.md "The level schedule"). With the one-dispatch schedule 32 is
  /// 1.0–1.17× faster than 16 on an H200 (docs/BENCHMARKS.md "Pair records, Q before the waits,
  /// 32-row tasks"), 8 slower ("The sweep"); 128 (the
  /// default panel width) cuts nothing.
  std::uint32_t solve_task_rows = 32;
  /// With at most this many columns (m + k), each invocation of a solve task loads its share of
  /// the pair's rows of Q into registers before the pair's waits, so the loads overlap the wait
  /// for the source's updates instead of following it (Q is fixed during the solve; docs/gpu.md
  /// "Device, per compute()"); 0: never. Only where a share (the widest panel / solve_parts) is at
  /// most 32 entries. The same W to the bit either way. On an H200 it solves 1.1–1.4× faster at
  /// the scenario's m ≤ 26 (36 columns) up to 4864 vertices and 1.1–1.5× slower from 50 rows
  /// up (more tasks hold their registers while they wait; docs/BENCHMARKS.md "Pair records, Q
  /// before the waits, 32-row tasks").
  std::uint32_t solve_prefetch_columns = 40;
  /// The step's correction (ComplianceBackend::begin_correction) runs on the device for a factor
  /// with at least this many nonzeros in L, below it on the object's CPU solver (0: always on the
  /// device). On an H200 host the device's is faster than CHOLMOD's solve from the smallest liver
  /// up (0.136 against 0.224 ms at 146 k nonzeros; docs/BENCHMARKS.md "The correction on the device").
  std::size_t correction_min_factor_nonzeros = 0;
  /// Writes a timestamp after every level of the solve (last_level_times_ms()): where the solve's
  /// time goes, level by level, for the bench; off by default. Only with the levels schedule.
  bool time_levels = false;
  SolveSchedule solve_schedule = SolveSchedule::automatic;
  std::uint32_t gram_workgroup_size = 64;   ///< invocations per output entry of the W/W_O pass
  SolveColumnOrder column_order = SolveColumnOrder::tree;
  StagingMode staging = StagingMode::automatic;
};

}  // namespace isoneedle::gpu
