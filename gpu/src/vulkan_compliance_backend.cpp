#include "isoneedle/gpu/vulkan_compliance_backend.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <vector>

#include "isoneedle/core/assert.hpp"
#include "isoneedle/core/error.hpp"
#include "vulkan_context_impl.hpp"
#include "vulkan_raii.hpp"

#include "isoneedle/shaders/compliance_block_inverse.spv.h"
#include "isoneedle/shaders/compliance_forward_solve.spv.h"
#include "isoneedle/shaders/compliance_gram.spv.h"

namespace isoneedle::gpu {
namespace detail {

/// Mirrors `CompliancePushConstants` in shaders/common/compliance_push_constants.glsl (std430:
/// fourteen 8-byte buffer device addresses, then four uint: 128 bytes, the minimum every device
/// supports).
struct CompliancePushConstants {
  VkDeviceAddress col_ptr, row_index, values, diagonal, h_ptr, h_index, h_value, reach_ptr, reach, seg_ptr, seg, x,
      result, inv;
  std::uint32_t n, m, num_columns, is_ldlt;
};
static_assert(sizeof(CompliancePushConstants) == 128, "must match the GLSL push-constant block");

/// Columns per diagonal block of a panel (compliance_block_inverse.comp's workgroup size).
constexpr std::uint32_t k_block = 32;

}  // namespace detail

namespace {
constexpr double k_nan = std::numeric_limits<double>::quiet_NaN();
constexpr std::uint32_t k_query_count = 4;  // start, after the L upload copies, after solve, after Gram
}  // namespace

struct VulkanComplianceBackend::Impl {
  VulkanContext::Impl* ctx = nullptr;
  VkDevice device = VK_NULL_HANDLE;
  detail::UniquePipelineLayout layout;
  detail::ComputePipeline block_inverse;
  detail::ComputePipeline solve;
  detail::ComputePipeline gram;
  detail::UniqueCommandPool pool;
  detail::UniqueCommandBuffer cb;
  detail::UniqueFence fence;
  detail::UniqueQueryPool queries;
  bool timestamps = false;

  // Device arrays (grow-only, addressed by buffer device address). With `staging` (discrete GPUs)
  // the factor arrays live in device-only memory and are filled from mapped staging twins by
  // copies recorded at the start of the next compute(); otherwise they are mapped directly.
  // x is always device-only (the host never touches it); the rest is mapped.
  detail::DeviceBuffer col_ptr, row_index, values, diagonal, h_ptr, h_index, h_value, reach_ptr, reach, seg_ptr, seg, x,
      result, inv, blocks;
  detail::DeviceBuffer col_ptr_stage, row_index_stage, values_stage, diagonal_stage;
  bool staging = false;
  bool pattern_dirty = false;  // col_ptr/row_index staged, not yet copied
  bool values_dirty = false;   // values/diagonal staged, not yet copied
  bool inverses_stale = false; // new factor values: the block-inverse pass runs before the next solve
  std::uint32_t panel_cap = 1;  // widest panel = solve workgroup size
  std::size_t allocations = 0;
  std::size_t pattern_analyses = 0;

  // Factor pattern (host copies for the equality test and the reach computation).
  bool has_factor = false;
  std::uint64_t pattern_epoch = 0, values_epoch = 0;  // of the held factor (0: unknown)
  bool ldlt = false;
  int n = 0;
  std::vector<int> f_col_ptr, f_row_index, f_perm, inv_perm, parent;
  std::vector<int> panel_end;  // per column j of L: one past the last column of j's panel
  std::vector<int> panel_begin;                // per column j of L: the first column of j's panel
  std::vector<std::uint32_t> panel_inv;        // per first column f of a panel: offset of its inverses in `inv`
  std::uint32_t block_count = 0;               // diagonal blocks of all panels

  // Pattern of [H; H_O] and what was derived from it.
  bool h_valid = false;
  Index hm = -1, hk = -1;
  std::vector<int> h_outer, h_inner, ho_outer, ho_inner;
  std::vector<std::uint32_t> host_h_ptr, host_h_index, host_reach_ptr, host_reach, host_seg_ptr, host_seg, value_slot;
  std::vector<int> mark;

  bool in_flight = false;
  bool lost = false;
  InjectedFault fault = InjectedFault::none;
  double last_total_ms = k_nan;
  double last_solve_ms = k_nan;
  double last_upload_ms = k_nan;

  void ensure(detail::DeviceBuffer& b, std::size_t bytes, detail::BufferMemory use = detail::BufferMemory::upload) {
    if (!b.empty() && b.size() >= bytes) return;
    const std::size_t grown = b.empty() ? bytes : std::max<std::size_t>(bytes, b.size() + b.size() / 4);
    b = detail::DeviceBuffer();  // release before allocating the larger one
    b = detail::DeviceBuffer(ctx->physical, device, grown, use);
    ++allocations;
  }
  /// A factor array: device-only + mapped staging twin, or mapped directly. Returns where the host writes.
  void* ensure_factor(detail::DeviceBuffer& b, detail::DeviceBuffer& stage, std::size_t bytes) {
    if (!staging) {
      ensure(b, bytes);
      return b.mapped();
    }
    ensure(b, bytes, detail::BufferMemory::device);
    ensure(stage, bytes);
    return stage.mapped();
  }

  std::uint64_t timeout_ns() const {
    const auto t = ctx->fence_timeout.count();
    return t <= 0 ? 0u : static_cast<std::uint64_t>(t);
  }

  [[noreturn]] void fail_wait(VkResult r, const char* what) {
    if (r == VK_ERROR_DEVICE_LOST) lost = true;
    const double ms = static_cast<double>(ctx->fence_timeout.count()) * 1e-6;
    throw VulkanError("vkWaitForFences", r,
                      r == VK_TIMEOUT ? std::string(what) + ": fence deadline of " + std::to_string(ms) + " ms passed"
                                      : std::string(what));
  }

  /// Waits for a submission left running by an earlier timeout before touching its buffers.
  void finish_in_flight() {
    if (lost) throw VulkanError("VulkanComplianceBackend", VK_ERROR_DEVICE_LOST, "device was lost earlier");
    if (!in_flight) return;
    const VkFence f = fence.get();
    const VkResult r = vkWaitForFences(device, 1, &f, VK_TRUE, timeout_ns());
    if (r != VK_SUCCESS) fail_wait(r, "previous submission still running");
    in_flight = false;
  }

  void analyse_pattern(const SparseMatrix& H, const SparseMatrix& H_O);
  void record_and_submit(std::uint32_t m, std::uint32_t num_columns);
};

VulkanComplianceBackend::VulkanComplianceBackend(const ContextOptions& context_options,
                                                 const VulkanBackendOptions& options)
    : VulkanComplianceBackend(std::make_shared<VulkanContext>(context_options), options) {}

VulkanComplianceBackend::VulkanComplianceBackend(std::shared_ptr<VulkanContext> context,
                                                 const VulkanBackendOptions& options)
    : m_context(std::move(context)), m_impl(std::make_unique<Impl>()) {
  ISONEEDLE_ASSERT(m_context != nullptr, "VulkanComplianceBackend needs a context");
  Impl& s = *m_impl;
  s.ctx = &m_context->impl();
  s.device = s.ctx->device.get();
  const auto& limits = s.ctx->limits;
  if (limits.maxPushConstantsSize < sizeof(detail::CompliancePushConstants))
    throw VulkanError("vkGetPhysicalDeviceProperties", VK_ERROR_FEATURE_NOT_PRESENT,
                      "maxPushConstantsSize " + std::to_string(limits.maxPushConstantsSize) + " < " +
                          std::to_string(sizeof(detail::CompliancePushConstants)));

  VkPushConstantRange range{VK_SHADER_STAGE_COMPUTE_BIT, 0, sizeof(detail::CompliancePushConstants)};
  VkPipelineLayoutCreateInfo layout_info{VK_STRUCTURE_TYPE_PIPELINE_LAYOUT_CREATE_INFO};
  layout_info.pushConstantRangeCount = 1;
  layout_info.pPushConstantRanges = &range;
  VkPipelineLayout layout = VK_NULL_HANDLE;
  detail::check(vkCreatePipelineLayout(s.device, &layout_info, nullptr, &layout), "vkCreatePipelineLayout");
  s.layout = detail::UniquePipelineLayout(layout, {s.device});

  const std::uint32_t max_wg = std::min(limits.maxComputeWorkGroupSize[0], limits.maxComputeWorkGroupInvocations);
  auto clamp_wg = [&](std::uint32_t w) { return std::clamp<std::uint32_t>(w, 1u, max_wg); };
  s.block_inverse = detail::ComputePipeline(s.device, layout, isoneedle_spv_compliance_block_inverse,
                                            sizeof(isoneedle_spv_compliance_block_inverse), detail::k_block);
  s.solve = detail::ComputePipeline(s.device, layout, isoneedle_spv_compliance_forward_solve,
                                    sizeof(isoneedle_spv_compliance_forward_solve), clamp_wg(options.solve_workgroup_size));
  s.gram = detail::ComputePipeline(s.device, layout, isoneedle_spv_compliance_gram, sizeof(isoneedle_spv_compliance_gram),
                                   clamp_wg(options.gram_workgroup_size));
  s.panel_cap = s.solve.workgroup_size();
  // Discrete GPUs: L in VRAM through staging copies (host-visible memory there is either a small
  // BAR window or system memory read over PCIe on every use). Others: mapped memory is local.
  s.staging = options.staging == StagingMode::always ||
              (options.staging == StagingMode::automatic && m_context->device_info().type == "discrete");
  s.pool = detail::make_command_pool(s.device, s.ctx->queue_family);
  s.cb = detail::make_command_buffer(s.device, s.pool.get());
  s.fence = detail::make_fence(s.device);
  s.timestamps = s.ctx->timestamp_valid_bits > 0 && s.ctx->limits.timestampPeriod > 0.0f;
  if (s.timestamps) s.queries = detail::make_timestamp_query_pool(s.device, k_query_count);
}

VulkanComplianceBackend::~VulkanComplianceBackend() {
  if (m_impl && m_impl->in_flight && !m_impl->lost) {
    const VkFence f = m_impl->fence.get();
    if (vkWaitForFences(m_impl->device, 1, &f, VK_TRUE, m_impl->timeout_ns()) != VK_SUCCESS)
      vkDeviceWaitIdle(m_impl->device);  // nothing else is safe before freeing buffers in use
  }
}

std::string VulkanComplianceBackend::name() const { return "vulkan (" + m_context->device_info().name + ")"; }

void VulkanComplianceBackend::set_factor(const SparseFactor& f) {
  Impl& s = *m_impl;
  s.finish_in_flight();
  const int n = f.n;
  const std::size_t nnz = f.values.size();
  if (n <= 0) throw InputError("SparseFactor", "n = " + std::to_string(n) + ", expected > 0");
  if (f.values.size() != f.row_index.size() || f.col_ptr.size() != static_cast<std::size_t>(n) + 1 ||
      (!f.diagonal.empty() && f.diagonal.size() != static_cast<std::size_t>(n)))
    validate_factor_pattern(f);  // names what is wrong

  // The factor held: nothing to upload (a resident factor, e.g. a step of an asynchronous factor
  // update that found no new factor).
  if (s.has_factor && f.values_epoch != 0 && f.values_epoch == s.values_epoch && f.pattern_epoch == s.pattern_epoch) return;
  const bool same = s.has_factor && s.n == n &&
                    (f.pattern_epoch != 0 && f.pattern_epoch == s.pattern_epoch
                         ? true
                         : s.f_col_ptr == f.col_ptr && s.f_row_index == f.row_index && s.f_perm == f.perm);
  if (!same) {
    // New pattern: the shared validation (core/sparse_factor.hpp) gives P⁻¹; the elimination tree
    // is the factor's own parent array. Then the panels and the structure upload.
    std::vector<int> inv = validate_factor_pattern(f);
    std::vector<int> parent = f.parent;
    // Panels (supernodes): column j+1 joins j's panel if parent(j) = j+1 and the pattern of column
    // j below its diagonal equals the pattern of column j+1 (Ng & Peyton 1993; Davis 2006 §4.8),
    // up to panel_cap columns; the solve shader relies on exactly this nesting.
    std::vector<int> panel_end(n, n);
    {
      int first = 0;
      for (int j = 0; j < n; ++j) {
        bool join = j + 1 < n && static_cast<std::uint32_t>(j + 1 - first) < s.panel_cap;
        if (join) {
          const int b = f.col_ptr[j], e = f.col_ptr[j + 1], b1 = f.col_ptr[j + 1], e1 = f.col_ptr[j + 2];
          join = e - b == e1 - b1 + 1 && e - b >= 2 && f.row_index[b + 1] == j + 1 &&
                 std::equal(f.row_index.begin() + b + 1, f.row_index.begin() + e, f.row_index.begin() + b1);
        }
        if (!join) {
          for (int t = first; t <= j; ++t) panel_end[t] = j + 1;
          first = j + 1;
        }
      }
    }
    // Diagonal blocks of k_block columns from each panel's first column, their inverses packed
    // panel by panel (every block but a panel's last is full, so block t of the panel starting at
    // f sits at panel_inv[f] + t·k_block²: compliance_forward_solve.comp relies on it).
    std::vector<int> panel_begin(n, 0);
    std::vector<std::uint32_t> panel_inv(n, 0), table;
    std::size_t offset = 0;
    for (int f0 = 0; f0 < n; f0 = panel_end[f0]) {
      const int l = panel_end[f0];
      for (int t = f0; t < l; ++t) panel_begin[t] = f0;
      panel_inv[f0] = static_cast<std::uint32_t>(offset);
      for (int b0 = f0; b0 < l; b0 += static_cast<int>(detail::k_block)) {
        const auto bs = static_cast<std::uint32_t>(std::min(l - b0, static_cast<int>(detail::k_block)));
        table.insert(table.end(), {static_cast<std::uint32_t>(b0), bs, static_cast<std::uint32_t>(offset)});
        offset += std::size_t{bs} * bs;
      }
    }
    if (offset > std::numeric_limits<std::uint32_t>::max())
      throw InputError("SparseFactor", "the factor's diagonal blocks exceed 2^32 entries");
    s.ensure(s.blocks, sizeof(std::uint32_t) * table.size());
    std::memcpy(s.blocks.mapped(), table.data(), sizeof(std::uint32_t) * table.size());
    s.ensure(s.inv, sizeof(double) * offset, detail::BufferMemory::device);
    s.block_count = static_cast<std::uint32_t>(table.size() / 3);
    s.panel_end = std::move(panel_end);
    s.panel_begin = std::move(panel_begin);
    s.panel_inv = std::move(panel_inv);
    s.f_col_ptr = f.col_ptr;
    s.f_row_index = f.row_index;
    s.f_perm = f.perm;
    s.inv_perm = std::move(inv);
    s.parent = std::move(parent);
    s.n = n;
    s.mark.assign(n, -1);
    s.h_valid = false;  // reaches depend on the factor pattern
    std::memcpy(s.ensure_factor(s.col_ptr, s.col_ptr_stage, sizeof(std::uint32_t) * (n + 1)), f.col_ptr.data(),
                sizeof(std::uint32_t) * (n + 1));
    std::memcpy(s.ensure_factor(s.row_index, s.row_index_stage, sizeof(std::uint32_t) * nnz), f.row_index.data(),
                sizeof(std::uint32_t) * nnz);
    s.pattern_dirty = s.staging;
  }
  std::memcpy(s.ensure_factor(s.values, s.values_stage, sizeof(double) * nnz), f.values.data(), sizeof(double) * nnz);
  s.ldlt = f.is_ldlt();
  double* d = static_cast<double*>(s.ensure_factor(s.diagonal, s.diagonal_stage, sizeof(double) * n));
  s.values_dirty = s.staging;
  s.inverses_stale = true;
  if (s.ldlt)
    std::memcpy(d, f.diagonal.data(), sizeof(double) * n);
  else
    std::fill(d, d + n, 1.0);  // LLᵀ: D = I
  s.pattern_epoch = f.pattern_epoch;
  s.values_epoch = f.values_epoch;
  s.has_factor = true;
}

void VulkanComplianceBackend::Impl::analyse_pattern(const SparseMatrix& H, const SparseMatrix& H_O) {
  const Index m = H.rows(), k = H_O.rows();
  const std::size_t cols = static_cast<std::size_t>(m + k);
  const std::size_t nnz_h = static_cast<std::size_t>(H.nonZeros());
  const std::size_t nnz_o = static_cast<std::size_t>(H_O.nonZeros());
  // Rows of [H; H_O] as columns of P [Hᵀ H_Oᵀ] (counting sort by row).
  host_h_ptr.assign(cols + 1, 0);
  for (std::size_t p = 0; p < nnz_h; ++p) ++host_h_ptr[H.innerIndexPtr()[p] + 1];
  for (std::size_t p = 0; p < nnz_o; ++p) ++host_h_ptr[m + H_O.innerIndexPtr()[p] + 1];
  for (std::size_t c = 0; c < cols; ++c) host_h_ptr[c + 1] += host_h_ptr[c];
  host_h_index.resize(nnz_h + nnz_o);
  value_slot.resize(nnz_h + nnz_o);
  std::vector<std::uint32_t> next(host_h_ptr.begin(), host_h_ptr.end() - 1);
  auto place = [&](const SparseMatrix& M, Index row_offset, std::size_t slot_offset) {
    for (Index j = 0; j < M.outerSize(); ++j)
      for (int p = M.outerIndexPtr()[j]; p < M.outerIndexPtr()[j + 1]; ++p) {
        const std::uint32_t pos = next[row_offset + M.innerIndexPtr()[p]]++;
        host_h_index[pos] = static_cast<std::uint32_t>(inv_perm[j]);  // (P h)_k = h[perm[k]]
        value_slot[slot_offset + p] = pos;
      }
  };
  place(H, 0, 0);
  place(H_O, m, nnz_h);

  // Elimination-tree reach of each column: union of the tree paths from its nonzeros to the root
  // (Gilbert 1994; Davis 2006 §4.1), sorted ascending = a topological order of the solve.
  std::fill(mark.begin(), mark.end(), -1);
  host_reach_ptr.assign(cols + 1, 0);
  host_reach.clear();
  for (std::size_t c = 0; c < cols; ++c) {
    const std::size_t begin = host_reach.size();
    for (std::uint32_t p = host_h_ptr[c]; p < host_h_ptr[c + 1]; ++p)
      for (int i = static_cast<int>(host_h_index[p]); i != -1 && mark[i] != static_cast<int>(c); i = parent[i]) {
        mark[i] = static_cast<int>(c);
        host_reach.push_back(static_cast<std::uint32_t>(i));
      }
    std::sort(host_reach.begin() + static_cast<std::ptrdiff_t>(begin), host_reach.end());
    host_reach_ptr[c + 1] = static_cast<std::uint32_t>(host_reach.size());
  }
  // Panel segments of each reach: a reach node in panel [f, l) has l-1 as an ancestor through
  // the chain t → t+1 inside the panel, so the reach holds j..l-1 from its first node j there.
  host_seg_ptr.assign(cols + 1, 0);
  host_seg.clear();
  for (std::size_t c = 0; c < cols; ++c) {
    for (std::uint32_t t = host_reach_ptr[c]; t < host_reach_ptr[c + 1];) {
      const std::uint32_t j = host_reach[t];
      const std::uint32_t l = static_cast<std::uint32_t>(panel_end[j]);
      ISONEEDLE_ASSERT(t + (l - j) <= host_reach_ptr[c + 1] && host_reach[t + (l - j) - 1] == l - 1,
                       "reach must contain the rest of every panel it enters");
      const int f0 = panel_begin[j];
      host_seg.insert(host_seg.end(), {j, l, static_cast<std::uint32_t>(f0), panel_inv[static_cast<std::size_t>(f0)]});
      t += l - j;
    }
    host_seg_ptr[c + 1] = static_cast<std::uint32_t>(host_seg.size() / 4);
  }

  ensure(h_ptr, sizeof(std::uint32_t) * (cols + 1));
  ensure(h_index, sizeof(std::uint32_t) * host_h_index.size());
  ensure(reach_ptr, sizeof(std::uint32_t) * (cols + 1));
  ensure(reach, sizeof(std::uint32_t) * host_reach.size());
  std::memcpy(h_ptr.mapped(), host_h_ptr.data(), sizeof(std::uint32_t) * (cols + 1));
  std::memcpy(h_index.mapped(), host_h_index.data(), sizeof(std::uint32_t) * host_h_index.size());
  std::memcpy(reach_ptr.mapped(), host_reach_ptr.data(), sizeof(std::uint32_t) * (cols + 1));
  std::memcpy(reach.mapped(), host_reach.data(), sizeof(std::uint32_t) * host_reach.size());
  ensure(seg_ptr, sizeof(std::uint32_t) * (cols + 1));
  ensure(seg, sizeof(std::uint32_t) * host_seg.size());
  std::memcpy(seg_ptr.mapped(), host_seg_ptr.data(), sizeof(std::uint32_t) * (cols + 1));
  std::memcpy(seg.mapped(), host_seg.data(), sizeof(std::uint32_t) * host_seg.size());

  hm = m;
  hk = k;
  h_outer.assign(H.outerIndexPtr(), H.outerIndexPtr() + H.outerSize() + 1);
  h_inner.assign(H.innerIndexPtr(), H.innerIndexPtr() + nnz_h);
  ho_outer.assign(H_O.outerIndexPtr(), H_O.outerIndexPtr() + H_O.outerSize() + 1);
  ho_inner.assign(H_O.innerIndexPtr(), H_O.innerIndexPtr() + nnz_o);
  h_valid = true;
  ++pattern_analyses;
}

void VulkanComplianceBackend::Impl::record_and_submit(std::uint32_t m, std::uint32_t num_columns) {
  detail::CompliancePushConstants pc{};
  pc.col_ptr = col_ptr.address();
  pc.row_index = row_index.address();
  pc.values = values.address();
  pc.diagonal = diagonal.address();
  pc.h_ptr = h_ptr.address();
  pc.h_index = h_index.address();
  pc.h_value = h_value.address();
  pc.reach_ptr = reach_ptr.address();
  pc.reach = reach.address();
  pc.seg_ptr = seg_ptr.address();
  pc.seg = seg.address();
  pc.x = x.address();
  pc.result = result.address();
  pc.inv = inv.address();
  pc.n = static_cast<std::uint32_t>(n);
  pc.m = m;
  pc.num_columns = num_columns;
  pc.is_ldlt = ldlt ? 1u : 0u;

  const std::uint32_t max_groups = std::min(ctx->limits.maxComputeWorkGroupCount[0], ctx->limits.maxComputeWorkGroupCount[1]);
  if (num_columns > max_groups)
    throw InputError("VulkanComplianceBackend", "m+k = " + std::to_string(num_columns) +
                                                    " exceeds maxComputeWorkGroupCount = " + std::to_string(max_groups));

  VkCommandBuffer c = cb.get();
  detail::check(vkResetCommandBuffer(c, 0), "vkResetCommandBuffer");
  VkCommandBufferBeginInfo begin{VK_STRUCTURE_TYPE_COMMAND_BUFFER_BEGIN_INFO};
  begin.flags = VK_COMMAND_BUFFER_USAGE_ONE_TIME_SUBMIT_BIT;
  detail::check(vkBeginCommandBuffer(c, &begin), "vkBeginCommandBuffer");
  if (timestamps) {
    vkCmdResetQueryPool(c, queries.get(), 0, k_query_count);
    vkCmdWriteTimestamp(c, VK_PIPELINE_STAGE_TOP_OF_PIPE_BIT, queries.get(), 0);
  }
  if (pattern_dirty || values_dirty) {
    // Staged factor arrays → device-only buffers, then visible to the solve shader.
    auto copy = [&](const detail::DeviceBuffer& from, const detail::DeviceBuffer& to, std::size_t bytes) {
      const VkBufferCopy region{0, 0, bytes};
      vkCmdCopyBuffer(c, from.buffer(), to.buffer(), 1, &region);
    };
    const std::size_t nnz = f_row_index.size();
    if (pattern_dirty) {
      copy(col_ptr_stage, col_ptr, sizeof(std::uint32_t) * (f_col_ptr.size()));
      copy(row_index_stage, row_index, sizeof(std::uint32_t) * nnz);
    }
    if (values_dirty) {
      copy(values_stage, values, sizeof(double) * nnz);
      copy(diagonal_stage, diagonal, sizeof(double) * static_cast<std::size_t>(n));
    }
    VkMemoryBarrier uploaded{VK_STRUCTURE_TYPE_MEMORY_BARRIER};
    uploaded.srcAccessMask = VK_ACCESS_TRANSFER_WRITE_BIT;
    uploaded.dstAccessMask = VK_ACCESS_SHADER_READ_BIT;
    // Reason: the shaders read L, D and col_ptr that the copies just wrote.
    vkCmdPipelineBarrier(c, VK_PIPELINE_STAGE_TRANSFER_BIT, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, 0, 1, &uploaded, 0,
                         nullptr, 0, nullptr);
  }
  if (inverses_stale) {
    // Diagonal-block inverses of the new factor (compliance_block_inverse.comp: `seg` = the block
    // table, `num_columns` = the block count), then visible to the solve.
    detail::CompliancePushConstants bpc = pc;
    bpc.seg = blocks.address();
    bpc.num_columns = block_count;
    vkCmdPushConstants(c, layout.get(), VK_SHADER_STAGE_COMPUTE_BIT, 0, sizeof(bpc), &bpc);
    vkCmdBindPipeline(c, VK_PIPELINE_BIND_POINT_COMPUTE, block_inverse.get());
    vkCmdDispatch(c, std::min(block_count, ctx->limits.maxComputeWorkGroupCount[0]), 1, 1);
    VkMemoryBarrier inverted{VK_STRUCTURE_TYPE_MEMORY_BARRIER};
    inverted.srcAccessMask = VK_ACCESS_SHADER_WRITE_BIT;
    inverted.dstAccessMask = VK_ACCESS_SHADER_READ_BIT;
    // Reason: the solve reads the block inverses this pass wrote.
    vkCmdPipelineBarrier(c, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, 0, 1, &inverted, 0,
                         nullptr, 0, nullptr);
  }
  if (timestamps) vkCmdWriteTimestamp(c, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, queries.get(), 1);
  vkCmdPushConstants(c, layout.get(), VK_SHADER_STAGE_COMPUTE_BIT, 0, sizeof(pc), &pc);
  vkCmdBindPipeline(c, VK_PIPELINE_BIND_POINT_COMPUTE, solve.get());
  vkCmdDispatch(c, num_columns, 1, 1);
  if (timestamps) vkCmdWriteTimestamp(c, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, queries.get(), 2);

  VkMemoryBarrier x_ready{VK_STRUCTURE_TYPE_MEMORY_BARRIER};
  x_ready.srcAccessMask = VK_ACCESS_SHADER_WRITE_BIT;
  x_ready.dstAccessMask = VK_ACCESS_SHADER_READ_BIT;
  // Reason: the Gram pass reads the columns of X that the solve dispatch wrote.
  vkCmdPipelineBarrier(c, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, 0, 1, &x_ready, 0,
                       nullptr, 0, nullptr);

  vkCmdBindPipeline(c, VK_PIPELINE_BIND_POINT_COMPUTE, gram.get());
  vkCmdDispatch(c, num_columns, m, 1);
  if (timestamps) vkCmdWriteTimestamp(c, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, queries.get(), 3);

  VkMemoryBarrier w_ready{VK_STRUCTURE_TYPE_MEMORY_BARRIER};
  w_ready.srcAccessMask = VK_ACCESS_SHADER_WRITE_BIT;
  w_ready.dstAccessMask = VK_ACCESS_HOST_READ_BIT;
  // Reason: the host reads W and W_O through the mapped result buffer after the fence.
  vkCmdPipelineBarrier(c, VK_PIPELINE_STAGE_COMPUTE_SHADER_BIT, VK_PIPELINE_STAGE_HOST_BIT, 0, 1, &w_ready, 0, nullptr,
                       0, nullptr);
  detail::check(vkEndCommandBuffer(c), "vkEndCommandBuffer");

  const VkFence f = fence.get();
  detail::check(vkResetFences(device, 1, &f), "vkResetFences");
  VkSubmitInfo submit{VK_STRUCTURE_TYPE_SUBMIT_INFO};
  submit.commandBufferCount = 1;
  submit.pCommandBuffers = &c;
  // Host writes to the mapped (coherent) inputs are made visible by the submission itself.
  VkResult sr = VK_SUCCESS;
  {
    const std::lock_guard queue_lock(ctx->queue_mutex);
    sr = vkQueueSubmit(ctx->queue, 1, &submit, f);
  }
  if (sr == VK_ERROR_DEVICE_LOST) lost = true;
  detail::check(sr, "vkQueueSubmit");
  in_flight = true;

  const VkResult wr = vkWaitForFences(device, 1, &f, VK_TRUE, timeout_ns());
  if (wr != VK_SUCCESS) fail_wait(wr, "W/W_O assembly");
  in_flight = false;
  pattern_dirty = values_dirty = inverses_stale = false;  // the copies and the block inverses have run
  const InjectedFault injected = fault;
  fault = InjectedFault::none;
  if (injected == InjectedFault::fence_timeout) fail_wait(VK_TIMEOUT, "injected fence timeout (test hook)");
  if (injected == InjectedFault::device_lost) fail_wait(VK_ERROR_DEVICE_LOST, "injected device loss (test hook)");

  last_total_ms = last_solve_ms = last_upload_ms = k_nan;
  if (timestamps) {
    std::uint64_t t[k_query_count] = {};
    const VkResult qr = vkGetQueryPoolResults(device, queries.get(), 0, k_query_count, sizeof(t), t, sizeof(std::uint64_t),
                                              VK_QUERY_RESULT_64_BIT);
    if (qr == VK_SUCCESS) {
      const std::uint32_t bits = ctx->timestamp_valid_bits;
      const std::uint64_t mask = bits >= 64 ? ~0ull : ((1ull << bits) - 1);
      const double tick_ms = static_cast<double>(ctx->limits.timestampPeriod) * 1e-6;
      last_upload_ms = static_cast<double>((t[1] - t[0]) & mask) * tick_ms;
      last_solve_ms = static_cast<double>((t[2] - t[1]) & mask) * tick_ms;
      last_total_ms = static_cast<double>((t[3] - t[0]) & mask) * tick_ms;
    } else if (qr != VK_NOT_READY) {
      detail::check(qr, "vkGetQueryPoolResults");
    }  // VK_NOT_READY: no time for this step (NaN), the results themselves are complete
  }
}

void VulkanComplianceBackend::compute(const SparseMatrix& H_in, const SparseMatrix& H_O_in, MatrixX& W, MatrixX& W_O) {
  Impl& s = *m_impl;
  ISONEEDLE_ASSERT(s.has_factor, "VulkanComplianceBackend::compute() before set_factor()");
  ISONEEDLE_ASSERT(H_in.cols() == s.n, "H must have n columns");
  ISONEEDLE_ASSERT(H_O_in.rows() == 0 || H_O_in.cols() == s.n, "H_O must have n columns");
  s.finish_in_flight();
  const Index m = H_in.rows(), k = H_O_in.rows();
  W.resize(m, m);
  W_O.resize(k, m);
  s.last_total_ms = s.last_solve_ms = s.last_upload_ms = k_nan;
  if (m == 0) return;

  // Compressed storage is what the pattern cache compares; copy only if the caller's is not.
  SparseMatrix H_copy, H_O_copy;
  const SparseMatrix* Hp = &H_in;
  const SparseMatrix* Op = &H_O_in;
  if (!H_in.isCompressed()) { H_copy = H_in; H_copy.makeCompressed(); Hp = &H_copy; }
  if (!H_O_in.isCompressed() || (k == 0 && H_O_in.cols() != s.n)) {
    H_O_copy = k == 0 ? SparseMatrix(0, s.n) : H_O_in;
    H_O_copy.makeCompressed();
    Op = &H_O_copy;
  }
  const SparseMatrix& H = *Hp;
  const SparseMatrix& H_O = *Op;
  const std::uint64_t cols = static_cast<std::uint64_t>(m + k);
  if (cols * static_cast<std::uint64_t>(s.n) >= (1ull << 32))
    throw InputError("VulkanComplianceBackend", "n*(m+k) = " + std::to_string(cols * s.n) +
                                                    " exceeds the 32-bit index range of the shaders");

  auto same_array = [](const std::vector<int>& v, const int* p, std::size_t len) {
    return v.size() == len && std::equal(v.begin(), v.end(), p);
  };
  const bool same_pattern =
      s.h_valid && s.hm == m && s.hk == k &&
      same_array(s.h_outer, H.outerIndexPtr(), static_cast<std::size_t>(H.outerSize()) + 1) &&
      same_array(s.h_inner, H.innerIndexPtr(), static_cast<std::size_t>(H.nonZeros())) &&
      same_array(s.ho_outer, H_O.outerIndexPtr(), static_cast<std::size_t>(H_O.outerSize()) + 1) &&
      same_array(s.ho_inner, H_O.innerIndexPtr(), static_cast<std::size_t>(H_O.nonZeros()));
  if (!same_pattern) s.analyse_pattern(H, H_O);

  const std::size_t nnz_h = static_cast<std::size_t>(H.nonZeros());
  const std::size_t nnz_o = static_cast<std::size_t>(H_O.nonZeros());
  s.ensure(s.h_value, sizeof(double) * (nnz_h + nnz_o));
  double* hv = s.h_value.data<double>();
  for (std::size_t p = 0; p < nnz_h; ++p) hv[s.value_slot[p]] = H.valuePtr()[p];
  for (std::size_t p = 0; p < nnz_o; ++p) hv[s.value_slot[nnz_h + p]] = H_O.valuePtr()[p];
  s.ensure(s.x, sizeof(double) * cols * static_cast<std::size_t>(s.n), detail::BufferMemory::device);
  s.ensure(s.result, sizeof(double) * cols * static_cast<std::size_t>(m), detail::BufferMemory::readback);

  s.record_and_submit(static_cast<std::uint32_t>(m), static_cast<std::uint32_t>(cols));

  const double* out = s.result.data<double>();
  for (Index c = 0; c < m; ++c) {
    for (Index r = 0; r < m; ++r) W(r, c) = out[r + cols * c];
    for (Index r = 0; r < k; ++r) W_O(r, c) = out[m + r + cols * c];
  }
}

double VulkanComplianceBackend::last_gpu_time_ms() const { return m_impl->last_total_ms; }
double VulkanComplianceBackend::last_solve_time_ms() const { return m_impl->last_solve_ms; }
double VulkanComplianceBackend::last_upload_time_ms() const { return m_impl->last_upload_ms; }
bool VulkanComplianceBackend::uses_staging() const { return m_impl->staging; }
std::size_t VulkanComplianceBackend::panel_count() const {
  const Impl& s = *m_impl;
  std::size_t count = 0;
  for (std::size_t j = 0; j < s.panel_end.size(); ++j) count += (j + 1 == static_cast<std::size_t>(s.panel_end[j])) ? 1 : 0;
  return count;
}
std::size_t VulkanComplianceBackend::diagonal_block_count() const { return m_impl->block_count; }
std::size_t VulkanComplianceBackend::buffer_allocation_count() const { return m_impl->allocations; }
std::size_t VulkanComplianceBackend::pattern_analysis_count() const { return m_impl->pattern_analyses; }
std::size_t VulkanComplianceBackend::device_bytes() const {
  const Impl& s = *m_impl;
  std::size_t total = 0;
  for (const auto* b : {&s.col_ptr, &s.row_index, &s.values, &s.diagonal, &s.h_ptr, &s.h_index, &s.h_value,
                        &s.reach_ptr, &s.reach, &s.seg_ptr, &s.seg, &s.x, &s.result, &s.col_ptr_stage,
                        &s.row_index_stage, &s.values_stage, &s.diagonal_stage, &s.inv, &s.blocks})
    total += b->size();
  return total;
}
void VulkanComplianceBackend::inject_fault_for_test(InjectedFault fault) { m_impl->fault = fault; }

}  // namespace isoneedle::gpu
