// One object's device arrays: see compliance_buffers.hpp.
#include "compliance_buffers.hpp"

#include <algorithm>

namespace isoneedle::gpu::detail {

ComplianceBuffers::ComplianceBuffers(VkPhysicalDevice physical, VkDevice device, bool staging_)
    : staging(staging_), m_physical(physical), m_device(device) {}

void ComplianceBuffers::ensure(DeviceBuffer& b, std::size_t bytes, BufferMemory use) {
  if (!b.empty() && b.size() >= bytes) return;
  const std::size_t grown = b.empty() ? bytes : std::max<std::size_t>(bytes, b.size() + b.size() / 4);
  b = DeviceBuffer();  // release before allocating the larger one
  b = DeviceBuffer(m_physical, m_device, grown, use);
  ++allocations;
}

void* ComplianceBuffers::ensure_factor(DeviceBuffer& b, DeviceBuffer& stage, std::size_t bytes) {
  if (!staging) {
    ensure(b, bytes);
    return b.mapped();
  }
  ensure(b, bytes, BufferMemory::device);
  ensure(stage, bytes);
  return stage.mapped();
}

std::size_t ComplianceBuffers::device_bytes() const {
  std::size_t total = 0;
  for (const DeviceBuffer* b : {&perm, &backward_blocks, &lambda, &z, &w, &dx, &col_ptr, &row_index, &values, &diagonal, &h_ptr,
                                &h_index, &h_value, &reach_ptr, &reach, &active_rows, &tasks, &pairs, &sync, &counters, &y, &x,
                                &result, &q, &q_table, &col_ptr_stage, &row_index_stage, &values_stage, &diagonal_stage})
    total += b->size();
  return total;
}

}  // namespace isoneedle::gpu::detail
