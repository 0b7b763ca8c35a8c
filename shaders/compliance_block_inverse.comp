#version 460
// Inverses of the diagonal blocks of L's panels, once per new factor (before the solve of
// compliance_forward_solve.comp, which then needs no barrier per panel column): docs/design.md §5.
// Mirrors VulkanComplianceBackend::compute() (gpu/src/vulkan_compliance_backend.cpp), the pass
// recorded first when set_factor() gave new values.
//
// A panel f..l-1 (see compliance_forward_solve.comp) is cut into blocks of 32 columns from f: block
// [b0, b0+bs). Its diagonal block L_BB is dense lower triangular, L(b0+r, b0+q) at
// col_ptr[b0+q] + (r-q). This pass writes Inv = L_BB⁻¹ (lower triangle, column-major, Inv(r, q) at
// offset + q*bs + r), with the unit diagonal of LDLᵀ (D stays separate) or L's own for LLᵀ.
// A trailing sub-block of Inv is the inverse of the trailing sub-block of L_BB, so a reach that
// enters the block at column a uses Inv(a-b0.., a-b0..) as is.
//
// For this pass the push constants' `seg` points to the block table (first, size, offset) per
// block and `num_columns` is the block count. One workgroup of 32 per block (strided over blocks
// if there are more than workgroups); invocation q solves L_BB y = e_q by substitution, keeping y
// in its own column of shared memory (no barrier: no invocation reads another's column).
#extension GL_GOOGLE_include_directive : require
#include "compliance_push_constants.glsl"

layout(local_size_x_id = 0, local_size_y = 1, local_size_z = 1) in;  // 32 (host-set)

shared double y[32 * 32];  // y[r * 32 + q]: column q of the block's inverse

void main() {
  const uint q = gl_LocalInvocationID.x;
  const bool llt = pc.is_ldlt == 0u;
  for (uint b = gl_WorkGroupID.x; b < pc.num_columns; b += gl_NumWorkGroups.x) {
    const uint first = pc.seg.v[3u * b];
    const uint bs = pc.seg.v[3u * b + 1u];
    const uint offset = pc.seg.v[3u * b + 2u];
    if (q >= bs) continue;
    for (uint r = q; r < bs; ++r) {
      double acc = r == q ? 1.0 : 0.0;
      for (uint k = q; k < r; ++k) acc -= pc.values.v[pc.col_ptr.v[first + k] + (r - k)] * y[k * 32u + q];
      const double v = llt ? acc / pc.values.v[pc.col_ptr.v[first + r]] : acc;
      y[r * 32u + q] = v;
      pc.inv.v[offset + q * bs + r] = v;
    }
  }
}
