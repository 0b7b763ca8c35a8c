#pragma once
// Private to isoneedle::gpu: one object's device arrays for the compliance kernels, grow-only and
// addressed by buffer device address (docs/gpu.md "Buffers").
#include <cstddef>
#include <cstring>
#include <vector>

#include "vulkan_raii.hpp"

namespace isoneedle::gpu::detail {

/// With `staging` (discrete GPUs) the factor arrays live in device-only memory and are filled from
/// mapped staging twins by copies recorded at the start of the next submission (`pattern_dirty`,
/// `values_dirty`); otherwise they are mapped directly. q, y, x, z, w and the counters are always
/// device-only (the host never touches them); the rest is mapped. A buffer grows by at least a
/// quarter when it must grow; equal or smaller sizes allocate nothing.
struct ComplianceBuffers {
  ComplianceBuffers(VkPhysicalDevice physical, VkDevice device, bool staging);

  // The factor: L (CSC), D, Q = the panels' partitioned inverses and its table.
  DeviceBuffer col_ptr, row_index, values, diagonal, q, q_table;
  DeviceBuffer col_ptr_stage, row_index_stage, values_stage, diagonal_stage;
  // The rows: the columns of P [Hᵀ H_Oᵀ], the active rows, the reaches, the solve's schedule,
  // Y and X, and [W; W_O] (read back).
  DeviceBuffer h_ptr, h_index, h_value, active_rows, reach_ptr, reach, tasks, pairs, y, x, result;
  // The one-dispatch solve (SolveSchedule::dataflow): per task its wait and signal (a pair's wait
  // is in the pair); the counters (zeroed per solve), the last of which counts the waits that ran
  // out, copied to wait_status for the host.
  DeviceBuffer sync, counters, wait_status;
  // The correction: perm and the panels' column blocks level by level from the root (per factor pattern), λ, z
  // and w, dx (read back).
  DeviceBuffer perm, backward_blocks, lambda, z, w, dx;

  bool staging = false;
  bool pattern_dirty = false;  ///< col_ptr/row_index staged, not yet copied
  bool values_dirty = false;   ///< values/diagonal staged, not yet copied
  std::size_t allocations = 0;  ///< buffer allocations so far

  /// `b` holds at least `bytes` (contents lost when it grows).
  void ensure(DeviceBuffer& b, std::size_t bytes, BufferMemory use = BufferMemory::upload);
  /// A factor array: device-only + mapped staging twin, or mapped directly. Returns where the host writes.
  void* ensure_factor(DeviceBuffer& b, DeviceBuffer& stage, std::size_t bytes);
  /// `b` (mapped) sized for and filled with `v`.
  template <class T>
  void upload(DeviceBuffer& b, const std::vector<T>& v) {
    ensure(b, sizeof(T) * v.size());
    if (!v.empty()) std::memcpy(b.mapped(), v.data(), sizeof(T) * v.size());
  }
  /// Bytes allocated now.
  std::size_t device_bytes() const;

private:
  VkPhysicalDevice m_physical;
  VkDevice m_device;
};

}  // namespace isoneedle::gpu::detail
